//! `etclip merge`: joins the folders of one evaluation's shards (or of any
//! runs that cover disjoint episodes with the same settings) into one run
//! folder, in the episode order of the unsharded run.
//!
//! A folder is taken only when its run finished (`summary.json`), lists what it
//! covered (`episodes.txt`) and has exactly one result for each of those
//! episodes; the folders must share every setting that changes results and,
//! when sharded, be the shards 0..N of one N, each once.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use serde_json::Value;

use crate::eval::{EpisodeResult, Tally};
use crate::report::{self, Summary};

#[derive(Debug, Clone, clap::Args)]
pub struct MergeArgs {
    /// Run folders to join (each with results.jsonl, episodes.txt and summary.json).
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Folder of the merged run.
    #[arg(long)]
    pub out: PathBuf,
}

/// Settings that differ between the parts of one evaluation without changing results.
/// (Which episodes each covers is checked against episodes.txt instead.)
const PER_PART: &[&str] = &[
    "out",
    "resume",
    "workers",
    "episode_timeout_s",
    "trace",
    "shard",
    "limit",
];

/// One finished run folder.
struct Part {
    dir: PathBuf,
    /// (index, count) from its settings.
    shard: Option<(usize, usize)>,
    settings: Value,
    wall_s: f64,
    /// Its results in the order of its episodes.txt.
    results: Vec<EpisodeResult>,
}

impl Part {
    fn read(dir: &Path) -> Result<Part> {
        let summary_path = dir.join("summary.json");
        let summary: Value = match std::fs::read_to_string(&summary_path) {
            Ok(t) => serde_json::from_str(&t)
                .with_context(|| format!("{}: not JSON", summary_path.display()))?,
            Err(_) => bail!(
                "{}: no summary.json: its run did not finish (finish it with `etclip eval ... --resume --out {}`)",
                dir.display(),
                dir.display()
            ),
        };
        let Some(planned) = report::read_planned(dir)? else {
            bail!(
                "{}: no {}: it was written by an etclip without it (rerun the shard)",
                dir.display(),
                report::PLANNED
            );
        };
        let mut by_id: HashMap<String, EpisodeResult> = HashMap::new();
        for r in report::read_results(dir)? {
            ensure!(
                planned.contains(&r.id),
                "{}: episode {} has a result but is not in its {}",
                dir.display(),
                r.id,
                report::PLANNED
            );
            let id = r.id.clone();
            if by_id.insert(id.clone(), r).is_some() {
                bail!("{}: episode {id} has more than one result", dir.display());
            }
        }
        let missing: Vec<&String> = planned.iter().filter(|id| !by_id.contains_key(*id)).collect();
        if let Some(first) = missing.first() {
            bail!(
                "{}: {} of its {} episodes have no result (first: {first}); finish it with `etclip eval ... --resume --out {}`",
                dir.display(),
                missing.len(),
                planned.len(),
                dir.display()
            );
        }
        let settings = summary["settings"].clone();
        let shard = serde_json::from_value(settings["shard"].clone())
            .with_context(|| format!("{}: field `settings.shard`", summary_path.display()))?;
        Ok(Part {
            dir: dir.to_path_buf(),
            shard,
            wall_s: summary["wall_s"].as_f64().unwrap_or(0.0),
            results: planned
                .iter()
                .map(|id| by_id.remove(id).expect("checked above"))
                .collect(),
            settings,
        })
    }

    /// The settings that must agree between parts.
    fn shared_settings(&self) -> Value {
        let mut s = self.settings.clone();
        if let Some(m) = s.as_object_mut() {
            for k in PER_PART {
                m.remove(*k);
            }
        }
        s
    }
}

/// The merged run: results in the unsharded run's order, and its summary.
pub struct Merged {
    pub results: Vec<EpisodeResult>,
    pub summary: Summary,
}

/// Reads and checks `dirs`, and joins them.
pub fn merge(dirs: &[PathBuf], out: &Path) -> Result<Merged> {
    ensure!(!dirs.is_empty(), "merge: no folders given");
    let mut given = HashSet::new();
    for d in dirs {
        ensure!(
            given.insert(d.canonicalize().unwrap_or_else(|_| d.clone())),
            "{} is given twice",
            d.display()
        );
    }
    let parts = dirs
        .iter()
        .map(|d| Part::read(d))
        .collect::<Result<Vec<_>>>()?;
    let first = &parts[0];
    for p in &parts[1..] {
        let (a, b) = (first.shared_settings(), p.shared_settings());
        if a != b {
            let key = a
                .as_object()
                .into_iter()
                .flatten()
                .map(|(k, _)| k)
                .find(|k| a[k.as_str()] != b[k.as_str()])
                .cloned()
                .unwrap_or_else(|| "settings".into());
            bail!(
                "{} and {} were run with different settings: `{key}` is {} in one and {} in the other",
                first.dir.display(),
                p.dir.display(),
                a[key.as_str()],
                b[key.as_str()]
            );
        }
    }
    let results = in_run_order(&parts)?;
    let mut seen: HashMap<&str, &Path> = HashMap::new();
    for p in &parts {
        for r in &p.results {
            if let Some(other) = seen.insert(&r.id, &p.dir) {
                bail!(
                    "episode {} is in both {} and {}: the folders overlap",
                    r.id,
                    other.display(),
                    p.dir.display()
                );
            }
        }
    }
    let mut tally = Tally::default();
    results.iter().for_each(|r| tally.add(r));
    let mut settings = first.settings.clone();
    settings["shard"] = Value::Null;
    settings["limit"] = Value::Null;
    settings["out"] = Value::from(out.display().to_string());
    settings["merged_from"] = dirs.iter().map(|d| d.display().to_string()).collect();
    // The parts ran side by side: the merged run took as long as the slowest.
    let wall_s = parts.iter().map(|p| p.wall_s).fold(0.0, f64::max);
    let summary = Summary::new(&tally, wall_s, settings);
    Ok(Merged { results, summary })
}

/// Shards 0..N of one N interleave back into the unsharded order (shard k
/// holds episodes k, k+N, ...); other folders follow one another as given.
fn in_run_order(parts: &[Part]) -> Result<Vec<EpisodeResult>> {
    let shards: Option<Vec<(usize, usize)>> = parts.iter().map(|p| p.shard).collect();
    let Some(shards) = shards else {
        ensure!(
            parts.iter().all(|p| p.shard.is_none()),
            "sharded and unsharded runs can't be merged: {} has no --shard",
            parts.iter().find(|p| p.shard.is_none()).expect("one").dir.display()
        );
        return Ok(parts.iter().flat_map(|p| p.results.iter().cloned()).collect());
    };
    let n = shards[0].1;
    let mut by_index: Vec<Option<&Part>> = vec![None; n];
    for (p, &(k, count)) in parts.iter().zip(&shards) {
        ensure!(
            count == n,
            "{} is shard {k}/{count} but {} is shard {}/{n}: not one evaluation",
            p.dir.display(),
            parts[0].dir.display(),
            shards[0].0
        );
        if let Some(other) = by_index[k].replace(p) {
            bail!(
                "shard {k}/{n} is given twice: {} and {}",
                other.dir.display(),
                p.dir.display()
            );
        }
    }
    let absent: Vec<String> = (0..n)
        .filter(|&k| by_index[k].is_none())
        .map(|k| format!("{k}/{n}"))
        .collect();
    ensure!(absent.is_empty(), "missing shard {}", absent.join(", "));
    let total: usize = parts.iter().map(|p| p.results.len()).sum();
    let mut cursors: Vec<_> = by_index.iter().flatten().map(|p| p.results.iter()).collect();
    let mut ordered = Vec::with_capacity(total);
    for i in 0..total {
        match cursors[i % n].next() {
            Some(r) => ordered.push(r.clone()),
            None => bail!(
                "shard {}/{n} has fewer episodes than its place in the run needs: the shards were not cut from one episode list",
                i % n
            ),
        }
    }
    Ok(ordered)
}

/// Writes the merged run into `out`: results.jsonl, episodes.txt, summary.json / .md.
pub fn write(out: &Path, m: &Merged) -> Result<()> {
    let mut lines = Vec::new();
    for r in &m.results {
        serde_json::to_writer(&mut lines, r)?;
        lines.push(b'\n');
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    report::write_whole(&out.join(report::RESULTS), &lines)?;
    report::write_planned(out, m.results.iter().map(|r| r.id.as_str()))?;
    report::write_summary(out, &m.summary)?;
    Ok(())
}

/// `etclip merge`: refuses an `--out` that already holds results or is one of the inputs.
pub fn command(args: &MergeArgs) -> Result<Summary> {
    let inputs: HashSet<PathBuf> = args
        .dirs
        .iter()
        .filter_map(|d| d.canonicalize().ok())
        .collect();
    ensure!(
        !args.out.canonicalize().is_ok_and(|o| inputs.contains(&o)),
        "--out {} is one of the folders to merge",
        args.out.display()
    );
    ensure!(
        !args.out.join(report::RESULTS).exists(),
        "{} exists: merge into a new folder",
        args.out.join(report::RESULTS).display()
    );
    let merged = merge(&args.dirs, &args.out)?;
    write(&args.out, &merged)?;
    Ok(merged.summary)
}
