//! `etclip export-leaderboard`: ALFRED's leaderboard submission from the runs
//! of tests_seen and tests_unseen, the file E.T.'s `leaderboard.py` writes:
//! `{"tests_seen": [{task_id: [api_action, ...]}, ...], "tests_unseen": [...]}`,
//! one entry per episode (trajectory x annotation), each api_action the THOR
//! call as ALFRED's `va_interact` returns it (`{"action": "MoveAhead", ...}`,
//! interactions with `objectId`, puts with `receptacleObjectId`), keys sorted,
//! indented by 4.
//!
//! The runs record the calls in each unscored episode's `api_actions`. The
//! export checks what the leaderboard server assumes: 1,533 and 1,529
//! episodes, each once, run with max_steps 1000 and max_fails 10.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use serde_json::Value;

use crate::eval::{EpisodeResult, Status};
use crate::report;

#[derive(Debug, Clone, clap::Args)]
pub struct LeaderboardArgs {
    /// Run folder of the tests_seen evaluation.
    #[arg(long)]
    pub seen: PathBuf,
    /// Run folder of the tests_unseen evaluation.
    #[arg(long)]
    pub unseen: PathBuf,
    /// The submission file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Export errored episodes with the empty action list instead of refusing.
    #[arg(long)]
    pub allow_errors: bool,
}

/// The splits and their episode counts (ALFRED's oct21.json).
pub const SPLITS: [(&str, usize); 2] = [("tests_seen", 1533), ("tests_unseen", 1529)];

/// The leaderboard's fixed limits (ALFRED's leaderboard.py: "DO NOT CHANGE").
const LIMITS: (usize, usize) = (1000, 10);

/// One split's entries, in the run's episode order.
pub fn split_entries(
    dir: &Path,
    split: &str,
    count: usize,
    allow_errors: bool,
) -> Result<Vec<Value>> {
    let results = report::read_results(dir)?;
    ensure!(
        !results.is_empty(),
        "{}: no results (run `etclip eval --split {split} ...` into it)",
        dir.display()
    );
    let mut seen = HashSet::new();
    let mut entries = Vec::with_capacity(results.len());
    for r in &results {
        ensure!(
            r.path.components().any(|c| c.as_os_str() == split),
            "{}: episode {} ({}) is not in {split}",
            dir.display(),
            r.id,
            r.path.display()
        );
        ensure!(
            seen.insert(r.id.as_str()),
            "{}: episode {} has more than one result",
            dir.display(),
            r.id
        );
        let limits = (
            r.env["max_steps"].as_u64().unwrap_or(0) as usize,
            r.env["max_fails"].as_u64().unwrap_or(0) as usize,
        );
        ensure!(
            limits == LIMITS,
            "{}: episode {} ran with max_steps {} and max_fails {}; the leaderboard fixes {} and {}",
            dir.display(),
            r.id,
            limits.0,
            limits.1,
            LIMITS.0,
            LIMITS.1
        );
        entries.push(entry(dir, r, allow_errors)?);
    }
    ensure!(
        entries.len() == count,
        "{}: {} episodes of {split}, the leaderboard wants all {count} (finish the run with `etclip eval --split {split} --resume --out {}`)",
        dir.display(),
        entries.len(),
        dir.display()
    );
    Ok(entries)
}

/// `{task_id: [api_action, ...]}` of one result.
fn entry(dir: &Path, r: &EpisodeResult, allow_errors: bool) -> Result<Value> {
    let actions = match (r.status, &r.api_actions) {
        (Status::Unscored, Some(a)) => a.clone(),
        (Status::Error, _) if allow_errors => Vec::new(),
        (Status::Error, _) => bail!(
            "{}: episode {} errored ({}); rerun it, or pass --allow-errors to submit it with no actions",
            dir.display(),
            r.id,
            r.error.as_deref().unwrap_or("no reason").lines().last().unwrap_or_default()
        ),
        _ => bail!(
            "{}: episode {} has no recorded api_actions (only test-split episodes, which have no goal, record them)",
            dir.display(),
            r.id
        ),
    };
    for (i, a) in actions.iter().enumerate() {
        ensure!(
            a["action"].is_string(),
            "{}: episode {}: api_actions[{i}] has no `action`",
            dir.display(),
            r.id
        );
    }
    let task_id = r
        .task_id
        .clone()
        .with_context(|| format!("{}: episode {}: no task_id", dir.display(), r.id))?;
    Ok(Value::Object([(task_id, Value::Array(actions))].into_iter().collect()))
}

/// The submission: both splits, checked.
pub fn submission(args: &LeaderboardArgs) -> Result<Value> {
    let mut out = BTreeMap::new();
    for ((split, count), dir) in SPLITS.iter().zip([&args.seen, &args.unseen]) {
        out.insert(
            split.to_string(),
            Value::Array(split_entries(dir, split, *count, args.allow_errors)?),
        );
    }
    Ok(Value::Object(out.into_iter().collect()))
}

/// `etclip export-leaderboard`: writes the file; returns its entry counts.
pub fn command(args: &LeaderboardArgs) -> Result<(usize, usize)> {
    let sub = submission(args)?;
    let mut bytes = Vec::new();
    let fmt = serde_json::ser::PrettyFormatter::with_indent(b"    ");
    serde::Serialize::serialize(&sub, &mut serde_json::Serializer::with_formatter(&mut bytes, fmt))?;
    bytes.push(b'\n');
    report::write_whole(&args.out, &bytes)?;
    let n = |s: &str| sub[s].as_array().map_or(0, Vec::len);
    Ok((n("tests_seen"), n("tests_unseen")))
}
