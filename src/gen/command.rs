//! The `etclip gen` subcommand: its flags (parsed once, at the edge) and the
//! entry function the binary calls, which returns the summary to print.

use std::path::PathBuf;

use clap::Args;

use serde_json::Value;

use crate::args::BackendArg;
use crate::env::{AlfredEnv, EnvSettings};
use crate::sim::{DepthMap, Frame, InstanceMap, Metadata, PySim, SimConfig, SimError, Simulator};

use super::{FloorPlan, GenConfig, GenError, GenReport, GenReporter};

#[derive(Debug, Clone, Args)]
pub struct GenArgs {
    /// Floor plans: ALFRED numbers ("1,2,10-12") or procedural ones ("procedural:1-5,201-205").
    #[arg(long)]
    pub floor_plans: String,
    /// Trajectories per task type and split.
    #[arg(long, default_value_t = 10)]
    pub per_type: usize,
    /// Seed of every draw: the same seed writes the same bytes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder: <split>/<task>/<trial>/traj_data.json and splits.json (oct21 form).
    #[arg(long)]
    pub out: PathBuf,
    /// Split name for floor plans outside ALFRED's unseen lists.
    #[arg(long, default_value = "train")]
    pub seen_split: String,
    /// Samples tried per wanted trajectory before a task type is given up.
    #[arg(long, default_value_t = 5)]
    pub tries: usize,
    /// Also replay every trajectory with the expert policy before writing it
    /// (as `etclip eval --policy expert` does; about twice the time).
    #[arg(long)]
    pub replay: bool,
    /// Simulator backend (real AI2-THOR needs the ai2thor package and a display).
    #[arg(long, value_enum, default_value = "stub")]
    pub backend: BackendArg,
}

impl GenArgs {
    pub fn config(&self) -> Result<GenConfig, GenError> {
        Ok(GenConfig {
            floor_plans: FloorPlan::parse_list(&self.floor_plans)?,
            per_type: self.per_type,
            seed: self.seed,
            out: self.out.clone(),
            seen_split: self.seen_split.clone(),
            tries_per_trajectory: self.tries.max(1),
            replay: self.replay,
        })
    }
}

/// Runs `etclip gen`; the text is the run's summary (counts, skips by reason, speed).
pub fn command(args: &GenArgs, progress: &mut dyn GenReporter) -> Result<String, GenError> {
    let cfg = args.config()?;
    let sim =
        PySim::start(&SimConfig::new(args.backend.into())).map_err(|source| GenError::Sim {
            scene: "(start)".into(),
            source,
        })?;
    let mut env = AlfredEnv::new(Counted { sim, calls: 0 }, EnvSettings::default());
    let report = super::run(&mut env, &cfg, progress)?;
    let calls = env.sim().calls;
    Ok(format!(
        "{}\n{calls} simulator calls ({:.0} per trajectory written, {:.0}/s)",
        summary(&report, &cfg),
        calls as f64 / report.written.max(1) as f64,
        calls as f64 / report.wall_s.max(1e-9)
    ))
}

/// A simulator that counts the calls it passes on (for the printed figures).
struct Counted<S> {
    sim: S,
    calls: usize,
}

impl<S: Simulator> Simulator for Counted<S> {
    fn reset(&mut self, scene: &str) -> Result<Metadata, SimError> {
        self.calls += 1;
        self.sim.reset(scene)
    }
    fn step(&mut self, action: &Value) -> Result<Metadata, SimError> {
        self.calls += 1;
        self.sim.step(action)
    }
    fn frame(&mut self) -> Result<Frame, SimError> {
        self.sim.frame()
    }
    fn instances(&mut self) -> Result<InstanceMap, SimError> {
        self.sim.instances()
    }
    fn drawn_instances(&mut self) -> Result<InstanceMap, SimError> {
        self.sim.drawn_instances()
    }
    fn depth(&mut self) -> Result<DepthMap, SimError> {
        self.sim.depth()
    }
}

/// The printed summary.
pub fn summary(r: &GenReport, cfg: &GenConfig) -> String {
    let mut s = format!(
        "wrote {} trajectories to {} ({} samples tried)\n",
        r.written,
        cfg.out.display(),
        r.tried
    );
    for (split, types) in &r.per_split_type {
        let parts: Vec<String> = types.iter().map(|(t, n)| format!("{t} {n}")).collect();
        s += &format!("  {split}: {}\n", parts.join(", "));
    }
    let skipped: usize = r.skipped.values().sum();
    s += &format!("skipped {skipped} samples\n");
    for (reason, n) in &r.skipped {
        s += &format!("  {n:5}  {reason}\n");
        if let Some(e) = r.examples.get(reason) {
            s += &format!("         first: {e}\n");
        }
    }
    for u in &r.unavailable {
        s += &format!("not generated: {u}\n");
    }
    s += &format!(
        "{:.1} trajectories/s on one core ({:.1} s)",
        r.trajectories_per_s, r.wall_s
    );
    s
}
