//! The step-by-step episode debugger: `etclip debug` (an interactive stepper over the same runner code as
//! `eval`, from a terminal or a script on stdin), `etclip replay` (re-run a trace on any backend, report the
//! first step that differs) and `etclip view` (a trace as one HTML page, see `crate::view`).

pub mod command;
pub mod recorder;
pub mod replay;
pub mod stepper;
pub mod traced;

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use clap::Args;

use crate::args::{BackendArg, EnvArgs, PolicyArgs, SourceArgs};
use crate::env::AlfredEnv;
use crate::episode::Episode;
use crate::loader::{self, Source};
use crate::sim::{Backend, PySim, SimConfig};
use crate::trace::{Trace, TraceError};

pub use stepper::Stepper;
pub use traced::TracedRunner;

#[derive(Debug, thiserror::Error)]
pub enum DebugError {
    #[error("{0}")]
    Usage(String),
    #[error(transparent)]
    Load(#[from] loader::LoadError),
    #[error(transparent)]
    Episode(#[from] loader::EpisodeError),
    #[error(transparent)]
    Trace(#[from] TraceError),
    #[error(transparent)]
    Step(#[from] stepper::StepError),
    #[error(transparent)]
    Replay(#[from] replay::ReplayError),
    #[error("starting the simulator: {0}")]
    Sim(#[from] crate::sim::SimError),
    #[error(transparent)]
    Policy(#[from] crate::agent::PolicyError),
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

#[derive(Debug, Clone, Args)]
pub struct DebugArgs {
    /// Episode id, "task_path:repeat_idx"; a unique part of an id is enough, and without ":N" it means annotation 0.
    pub episode_id: String,
    #[command(flatten)]
    pub source: SourceArgs,
    #[command(flatten)]
    pub policy: PolicyArgs,
    #[command(flatten)]
    pub env: EnvArgs,
    /// Write a trace of the steps taken (JSON lines + frames) into this folder.
    #[arg(long)]
    pub trace: Option<PathBuf>,
}

#[derive(Debug, Clone, Args)]
pub struct ReplayArgs {
    /// A trace folder (or its trace.jsonl).
    pub trace: PathBuf,
    /// Simulator the trace is re-run on.
    #[arg(long, value_enum, default_value = "stub")]
    pub backend: BackendArg,
}

#[derive(Debug, Clone, Args)]
pub struct ViewArgs {
    /// A trace folder (or its trace.jsonl), or an `eval --trace` folder of them (a page each and an index).
    pub trace: PathBuf,
    /// The HTML file to write (default: episode.html in the trace folder, index.html for a folder of them).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The per-episode trace folders of an `eval --trace DIR` folder (sorted), or None for one trace.
fn trace_folders(dir: &Path) -> Option<Vec<PathBuf>> {
    if !dir.is_dir() || dir.join("trace.jsonl").exists() {
        return None;
    }
    let mut found: Vec<PathBuf> =
        std::fs::read_dir(dir).ok()?.flatten().map(|e| e.path()).filter(|p| p.join("trace.jsonl").exists()).collect();
    found.sort();
    (!found.is_empty()).then_some(found)
}

/// One page per episode of an `eval --trace` folder, and an index.html linking them.
fn view_all(dir: &Path, episodes: &[PathBuf], out: Option<PathBuf>) -> Result<PathBuf, DebugError> {
    let mut links = String::new();
    for ep in episodes {
        crate::view::write_page(ep, &ep.join("episode.html"))?;
        let name = ep.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        links += &format!("<li><a href=\"{name}/episode.html\">{name}</a></li>\n");
    }
    let index = out.unwrap_or_else(|| dir.join("index.html"));
    let page = format!("<!doctype html><meta charset=\"utf-8\"><title>etclip traces</title>\n<h1>{} traced episodes</h1>\n<ul>\n{links}</ul>\n", episodes.len());
    std::fs::write(&index, page).map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", index.display())))?;
    Ok(index)
}

/// Finds one episode by id in `source`.
fn find_episode(args: &DebugArgs, source: &Source) -> Result<Episode, DebugError> {
    let refs = loader::list(source)?;
    let want = &args.episode_id;
    let exact = refs.iter().find(|r| r.id == *want || r.id == format!("{want}:0"));
    let found = match exact {
        Some(r) => r,
        None => {
            let mut partial: Vec<_> = refs.iter().filter(|r| r.id.contains(want.as_str())).collect();
            // Without ":N", a part of an id means its first annotation.
            if partial.len() > 1 && !want.contains(':') {
                partial.retain(|r| r.id.ends_with(":0"));
            }
            match partial.as_slice() {
                [one] => *one,
                [] => return Err(DebugError::Usage(format!("no episode {want:?} among the {} episodes listed", refs.len()))),
                many => {
                    let ids: Vec<&str> = many.iter().take(5).map(|r| r.id.as_str()).collect();
                    return Err(DebugError::Usage(format!("{want:?} matches {} episodes, e.g. {}", many.len(), ids.join(", "))));
                }
            }
        }
    };
    Ok(found.load(&mut None)?)
}

/// `etclip debug`: a session on stdin/stdout (with a prompt when stdin is a terminal).
pub fn debug_main(args: &DebugArgs) -> Result<(), DebugError> {
    let (source, _) = args.source.source().map_err(DebugError::Usage)?;
    let episode = find_episode(args, &source)?;
    let mut policy = crate::policy::build(&args.policy.spec().map_err(DebugError::Usage)?)?;
    let backend: Backend = args.env.backend.into();
    let sim = PySim::start(&SimConfig::new(backend).with_alfred_root(source.alfred_root()))?;
    let mut env = AlfredEnv::new(sim, args.env.settings());
    let trace = args.trace.as_deref().map(|d| (d, backend.name()));
    let mut stepper = Stepper::new(&mut env, policy.as_mut(), episode, trace)?;
    let stdin = std::io::stdin();
    let interactive = stdin.is_terminal();
    stepper.session(stdin.lock(), &mut std::io::stdout(), interactive)?;
    Ok(())
}

/// `etclip replay`: the report to print, and whether the replay matches the trace.
pub fn replay_main(args: &ReplayArgs) -> Result<(String, bool), DebugError> {
    let trace = Trace::load(&args.trace)?;
    let backend: Backend = args.backend.into();
    let sim = PySim::start(&SimConfig::new(backend))?;
    let mut env = AlfredEnv::new(sim, replay::replay_settings(&trace)?);
    let report = replay::replay(&trace, &mut env)?;
    let text = format!("{} on {}: {report}", trace.episode.episode_id, backend.name());
    Ok((text, report.difference.is_none()))
}

/// `etclip view`: writes the page and returns its path.
pub fn view_main(args: &ViewArgs) -> Result<PathBuf, DebugError> {
    if let Some(episodes) = trace_folders(&args.trace) {
        return view_all(&args.trace, &episodes, args.out.clone());
    }
    let out = args.out.clone().unwrap_or_else(|| {
        let dir = if args.trace.is_dir() { args.trace.clone() } else { args.trace.parent().map(PathBuf::from).unwrap_or_default() };
        dir.join("episode.html")
    });
    crate::view::write_page(&args.trace, &out)?;
    Ok(out)
}
