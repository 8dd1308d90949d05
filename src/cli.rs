//! The command line (clap derive), parsed once at the edge into plain
//! settings. No clap type goes past `main`.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};

use crate::env::{EnvSettings, StepCount};
use crate::eval::{EvalSettings, PolicySpec};
use crate::loader::{default_alfred_root, Source};
use crate::sim::Backend;

#[derive(Debug, Parser)]
#[command(
    name = "etclip",
    version,
    about = "Closed-loop evaluation and training of instruction-following agents on ALFRED"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Evaluate a policy closed-loop on episodes; writes results.jsonl, summary.json, summary.md.
    Eval(EvalArgs),
    /// Generate new ALFRED-format tasks with a planner expert; writes traj_data files and splits.json.
    Gen(crate::gen::command::GenArgs),
    /// Train the visual backbone on stub renders of expert frames, freeze it, cache frame features.
    PretrainVision(crate::train::command::PretrainVisionArgs),
    /// Train the E.T. policy from expert demonstrations (cached features from pretrain-vision).
    Train(crate::train::command::TrainArgs),
    /// Benchmarks.
    #[command(subcommand)]
    Bench(crate::train::command::BenchCommand),
    /// Step through one episode interactively (commands on stdin; type help).
    Debug(crate::debug::DebugArgs),
    /// Re-run a trace on a backend and report the first step whose outcome differs.
    Replay(crate::debug::ReplayArgs),
    /// Write a trace as one self-contained HTML page.
    View(crate::debug::ViewArgs),
    /// (internal) Run episodes sent on stdin, one JSON result per line on stdout.
    #[command(hide = true)]
    Worker,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum BackendArg {
    Stub,
    Thor,
}

impl From<BackendArg> for Backend {
    fn from(b: BackendArg) -> Backend {
        match b {
            BackendArg::Stub => Backend::Stub,
            BackendArg::Thor => Backend::Thor,
        }
    }
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum StepCountArg {
    /// ALFRED's eval: the stop step (and the failure that hits max-fails) is not counted.
    Alfred,
    /// E.T.'s eval: every decision counts.
    Et,
}

/// Where episodes come from (eval and debug).
#[derive(Debug, Clone, Args)]
pub struct SourceArgs {
    /// ALFRED root (default: $ALFRED_ROOT, else ../shared/alfred); used with --split.
    #[arg(long)]
    pub alfred_root: Option<PathBuf>,
    /// Split name in oct21.json (valid_seen, valid_unseen, tests_seen, ...). With
    /// --episodes, a split of that folder's splits.json.
    #[arg(long)]
    pub split: Option<String>,
    /// A folder of traj_data.json files (default: the embedded episodes/).
    #[arg(long, conflicts_with = "alfred_root")]
    pub episodes: Option<PathBuf>,
    /// One traj_data.json file.
    #[arg(long, conflicts_with_all = ["alfred_root", "episodes", "split"])]
    pub file: Option<PathBuf>,
}

impl SourceArgs {
    /// The episode source and its human-readable name.
    pub fn source(&self) -> Result<(Source, String), String> {
        Ok(if let Some(f) = &self.file {
            (Source::File(f.clone()), f.display().to_string())
        } else if let Some(dir) = &self.episodes {
            (
                Source::Dir {
                    dir: dir.clone(),
                    split: self.split.clone(),
                },
                dir.display().to_string(),
            )
        } else if let Some(split) = &self.split {
            let root = match &self.alfred_root {
                Some(r) => r.clone(),
                None => default_alfred_root(&repo_root())
                    .ok_or("--split needs ALFRED data: pass --alfred-root or set ALFRED_ROOT")?,
            };
            let name = format!("{split} ({})", root.display());
            (
                Source::AlfredRoot {
                    root,
                    split: split.clone(),
                },
                name,
            )
        } else {
            let dir = repo_root().join("episodes");
            let name = dir.display().to_string();
            (Source::Dir { dir, split: None }, name)
        })
    }
}

/// Which policy acts (eval and debug).
#[derive(Debug, Clone, Args)]
pub struct PolicyArgs {
    /// expert, random, or the path of an E.T. checkpoint.
    #[arg(long, default_value = "expert")]
    pub policy: String,
    /// Seed of the random policy.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

impl PolicyArgs {
    pub fn spec(&self) -> PolicySpec {
        PolicySpec::parse(&self.policy, self.seed)
    }
}

/// The simulator and ALFRED's environment settings (eval and debug).
#[derive(Debug, Clone, Args)]
pub struct EnvArgs {
    /// Simulator backend.
    #[arg(long, value_enum, default_value = "stub")]
    pub backend: BackendArg,
    #[arg(long, default_value_t = 1000)]
    pub max_steps: usize,
    #[arg(long, default_value_t = 10)]
    pub max_fails: usize,
    /// Step-count convention for path-length weighting.
    #[arg(long, value_enum, default_value = "alfred")]
    pub step_count: StepCountArg,
    /// E.T.'s obstruction fix (MoveAhead after a failed action becomes a rotation).
    #[arg(long)]
    pub obstruction_fix: bool,
    /// Turn off E.T.'s Sink -> SinkBasin fix in mask resolution.
    #[arg(long)]
    pub no_basin_fix: bool,
}

impl EnvArgs {
    pub fn settings(&self) -> EnvSettings {
        EnvSettings {
            max_steps: self.max_steps,
            max_fails: self.max_fails,
            step_count: match self.step_count {
                StepCountArg::Alfred => StepCount::Alfred,
                StepCountArg::Et => StepCount::Et,
            },
            obstruction_fix: self.obstruction_fix,
            basin_fix: !self.no_basin_fix,
            ..EnvSettings::default()
        }
    }
}

#[derive(Debug, Clone, Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub source: SourceArgs,
    #[command(flatten)]
    pub policy: PolicyArgs,
    #[command(flatten)]
    pub env: EnvArgs,
    /// Evaluate at most N episodes (after sharding).
    #[arg(long)]
    pub limit: Option<usize>,
    /// Run shard I of N (every N-th episode starting at I), e.g. 0/4.
    #[arg(long, value_parser = parse_shard)]
    pub shard: Option<(usize, usize)>,
    /// Output folder (default: runs/<source>-<policy>-<unix time>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Skip episodes already in <out>/results.jsonl and add to it.
    #[arg(long)]
    pub resume: bool,
    /// Replace an existing <out>/results.jsonl.
    #[arg(long, conflicts_with = "resume")]
    pub overwrite: bool,
    /// Worker subprocesses, each with its own simulator (0 = in this process).
    #[arg(long, default_value_t = 0)]
    pub workers: usize,
    /// Write a per-step trace (JSON lines + frames) of every episode into DIR/<episode> (in this process).
    #[arg(long, value_name = "DIR", conflicts_with = "workers")]
    pub trace: Option<PathBuf>,
    /// Kill a worker whose episode runs longer than SECS and record the episode as errored (needs --workers).
    #[arg(long, value_name = "SECS", requires = "workers")]
    pub episode_timeout: Option<f64>,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
    /// Print the resolved settings and exit.
    #[arg(long, hide = true)]
    pub show_settings: bool,
}

pub(crate) fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let (i, n) = s.split_once('/').ok_or("want I/N, e.g. 0/4")?;
    let (i, n): (usize, usize) = (
        i.parse().map_err(|_| "bad I")?,
        n.parse().map_err(|_| "bad N")?,
    );
    if n == 0 || i >= n {
        return Err(format!("shard {i}/{n}: want 0 <= I < N"));
    }
    Ok((i, n))
}

/// The repository root (the embedded episodes and sim_bridge live there).
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

impl EvalArgs {
    /// Resolves defaults (CLI > environment > built-in) into plain settings.
    pub fn settings(&self) -> Result<EvalSettings, String> {
        let (source_spec, source) = self.source.source()?;
        let policy = self.policy.spec();
        let out = self.out.clone().unwrap_or_else(|| {
            let tag = self
                .source
                .split
                .clone()
                .unwrap_or_else(|| "episodes".into());
            let pol = match &policy {
                PolicySpec::Checkpoint(p) => p
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                PolicySpec::Expert => "expert".into(),
                PolicySpec::Random { .. } => "random".into(),
            };
            let now = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            repo_root().join("runs").join(format!("{tag}-{pol}-{now}"))
        });
        if !self.resume && !self.overwrite && out.join(crate::report::RESULTS).exists() {
            return Err(format!(
                "{} exists: pass --resume to continue it or --overwrite to replace it",
                out.join(crate::report::RESULTS).display()
            ));
        }
        if self.episode_timeout.is_some() && self.workers == 0 {
            return Err("--episode-timeout needs --workers 1 or more (an in-process simulator can't be interrupted)".into());
        }
        Ok(EvalSettings {
            backend: self.env.backend.into(),
            source,
            source_spec,
            limit: self.limit,
            shard: self.shard,
            policy,
            out,
            resume: self.resume,
            workers: self.workers,
            trace: self.trace.clone(),
            episode_timeout_s: self.episode_timeout,
            env: self.env.settings(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn cli_definition_is_valid() {
        Cli::command().debug_assert();
    }

    #[test]
    fn shard_parses() {
        assert_eq!(parse_shard("1/4"), Ok((1, 4)));
        assert!(parse_shard("4/4").is_err());
    }
}
