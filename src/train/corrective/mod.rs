//! Corrective demonstrations (DART, Laskey et al. 2017): expert data shows only the expert's own
//! states, so a policy that leaves them once, as E.T. does at its first navigation decisions, has
//! never seen the way back. Here the expert's plan is replayed on the simulator with its navigation
//! perturbed ([`rollout`]): random wrong moves (DART) or a policy's own moves (DAgger), each followed
//! by the expert's re-planned route to where the subgoal ends. Rollouts that still complete the task
//! are featurised and kept ([`store`]); a perturbed step is an input, every expert step a target.

pub mod command;
pub mod rollout;
pub mod store;

use std::collections::HashSet;
use std::path::Path;

use crate::env::AlfredEnv;
use crate::episode::Episode;
use crate::gen::scene::Cell;
use crate::gen::{layout, FloorPlan};
use crate::nn::Rng;
use crate::sim::{Frame, SimError, Simulator};
use crate::train::data::{traj_key, FeatureStore};
use crate::train::frames::{featurise, ReplayError};
use crate::vision::Backbone;

use rollout::{rollout, ExpertPlan, Perturb, Rollout};
use store::{rollout_key, Manifest, StoreError};

#[derive(Debug, thiserror::Error)]
pub enum CorrectiveError {
    #[error(transparent)]
    Replay(Box<ReplayError>),
    #[error(transparent)]
    Store(#[from] StoreError),
}

impl From<ReplayError> for CorrectiveError {
    fn from(e: ReplayError) -> Self {
        Self::Replay(Box::new(e))
    }
}

/// What [`fill`] did.
#[derive(Debug, Default)]
pub struct FillReport {
    /// Trajectories whose rollouts were all on disk (or dropped) already.
    pub done_before: usize,
    /// Rollouts tried now, and those that completed their task and were saved.
    pub tried: usize,
    pub complete: usize,
    /// Rollouts not saved (key, reason), those of unusable trajectories among them.
    pub dropped: Vec<(String, String)>,
    /// Trajectories with nothing to correct: the unperturbed expert does not complete the task here,
    /// or the plan or the simulator failed (their rollouts are dropped, not tried).
    pub unusable: usize,
    /// Steps and perturbed steps of the saved rollouts.
    pub steps: usize,
    pub perturbed: usize,
}

/// Rolls out `manifest.per_trajectory` corrective trajectories of each episode's trajectory into `dir`
/// (rollout `k` of a trajectory draws from the seed and its key alone, so a resumed or sharded run
/// makes the same files), skipping those on disk or listed as dropped; dropped ones are appended to
/// `dropped_file`. Simulator and plan errors drop the trajectory; backbone and disk errors stop.
#[allow(clippy::too_many_arguments)]
pub fn fill<S: Simulator>(
    env: &mut AlfredEnv<S>,
    backbone: &Backbone,
    episodes: &[Episode],
    dir: &Path,
    manifest: &Manifest,
    perturb: &mut dyn Perturb,
    dropped_file: &Path,
    mut progress: impl FnMut(usize, &FillReport),
) -> Result<FillReport, CorrectiveError> {
    manifest.open(dir)?;
    let known_dropped = store::dropped(dir)?;
    let (mut report, mut layouts, mut seen) = (FillReport::default(), layout::Cache::default(), HashSet::new());
    for (i, ep) in episodes.iter().enumerate() {
        progress(i, &report);
        let traj = traj_key(ep);
        if !seen.insert(traj.clone()) {
            continue;
        }
        let todo: Vec<(usize, String)> = (0..manifest.per_trajectory)
            .map(|k| (k, rollout_key(&traj, k)))
            .filter(|(_, key)| !FeatureStore::file_for(dir, key).exists() && !known_dropped.contains(key))
            .collect();
        if todo.is_empty() {
            report.done_before += 1;
            continue;
        }
        let record = |report: &mut FillReport, key: &str, reason: String| -> Result<(), StoreError> {
            store::record_dropped(dropped_file, key, &reason)?;
            report.dropped.push((key.to_string(), reason));
            Ok(())
        };
        let plan = match expert_plan(env, &mut layouts, ep) {
            Ok(plan) => plan,
            Err(reason) => {
                report.unusable += 1;
                for (_, key) in &todo {
                    record(&mut report, key, reason.clone())?;
                }
                continue;
            }
        };
        report.tried += todo.len();
        for (_, key) in todo {
            let mut rng = Rng::derived(manifest.seed, &key);
            match rollout(env, ep, &plan.0, &plan.1, perturb, &mut rng, backbone.config().sight) {
                Ok(Rollout::Complete(t)) => {
                    let frames: Vec<&Frame> = t.frames.iter().collect();
                    store::save(dir, &key, &featurise(backbone, &frames, ep)?, &t.steps)?;
                    report.complete += 1;
                    report.steps += t.steps.len();
                    report.perturbed += t.steps.iter().filter(|s| s.perturbed).count();
                }
                Ok(Rollout::Failed(reason)) => record(&mut report, &key, reason)?,
                Err(e @ (ReplayError::Sim { .. } | ReplayError::Plan { .. })) => record(&mut report, &key, e.to_string())?,
                Err(e) => return Err(e.into()),
            }
        }
    }
    progress(episodes.len(), &report);
    Ok(report)
}

/// The expert plan of an episode and its floor plan's reachable grid, or why there is nothing to
/// correct (the unperturbed expert fails here, or the simulator or the plan does).
fn expert_plan<S: Simulator>(env: &mut AlfredEnv<S>, layouts: &mut layout::Cache, ep: &Episode) -> Result<(ExpertPlan, Vec<Cell>), String> {
    let scene = &ep.traj.scene;
    let fp = FloorPlan { name: scene.floor_plan.clone(), num: scene.scene_num as u32 };
    let cells = layouts.get(env.sim(), &fp).map_err(|e: SimError| format!("episode {}: reachable grid: {e}", ep.id))?.cells.clone();
    let plan = ExpertPlan::read(env, ep).map_err(|e| e.to_string())?.map_err(|reason| format!("expert: {reason}"))?;
    Ok((plan, cells))
}
