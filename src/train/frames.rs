//! Expert frames and their cached features: replay a trajectory's plan on the simulator through the
//! runner's [`AlfredEnv`] (the frame before each action and after the last: T = N + 1, as E.T.'s
//! `read_traj_images`), featurise with the frozen backbone, and keep only the compact features on disk
//! (64 x 7 x 7 f16 = 6 KB a frame; ALFRED train is about 2 GB), one safetensors file per trajectory.

use std::path::Path;

use crate::agent::{Policy, Sight};
use crate::env::{AlfredEnv, EnvSettings};
use crate::episode::Episode;
use crate::policy::ExpertPolicy;
use crate::sim::{Frame, SimError, Simulator};
use crate::train::data::{traj_key, DataError, FeatureStore};
use crate::vision::{cell_depths, cell_labels, Backbone};
use crate::vocab::Action;

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("episode {episode}: simulator: {source}")]
    Sim { episode: String, source: SimError },
    #[error("episode {episode}: {message}")]
    Plan { episode: String, message: String },
    #[error("episode {episode}: backbone: {source}")]
    Backbone { episode: String, source: candle_core::Error },
    #[error(transparent)]
    Data(#[from] DataError),
}

/// One expert frame, with the class shares and the depth of each cell of a grid over it (pretraining
/// labels, see [`crate::vision::cell_labels`] and [`cell_depths`]; empty unless asked for).
pub struct ExpertFrame {
    pub frame: Frame,
    pub cells: Vec<Vec<(u32, f32)>>,
    pub depths: Vec<f32>,
}

/// The N + 1 expert frames of an episode as `sight` shows them, with cell labels on a `grid` x `grid` grid on every `every`-th
/// frame when `labels` is `Some((grid, every))` (the instance masks cost more than the frame), and how many expert actions the simulator refused (the env should not end episodes early: see
/// [`replay_settings`]).
pub fn replay<S: Simulator>(
    env: &mut AlfredEnv<S>,
    episode: &Episode,
    sight: Sight,
    labels: Option<(usize, usize)>,
) -> Result<(Vec<ExpertFrame>, usize), ReplayError> {
    let sim_err = |source| ReplayError::Sim { episode: episode.id.clone(), source };
    let mut expert = ExpertPolicy::new();
    expert.reset(episode).map_err(|e| ReplayError::Plan { episode: episode.id.clone(), message: e.to_string() })?;
    env.reset(episode).map_err(sim_err)?;
    let (mut frames, mut refused) = (Vec::new(), 0);
    loop {
        let obs = env.observe(Some(sight)).map_err(sim_err)?;
        let frame = obs.frame.cloned().expect("a sight renders the frame");
        let decision = expert.act(&obs).map_err(|e| ReplayError::Plan { episode: episode.id.clone(), message: e.to_string() })?;
        let (cells, depths) = match labels {
            Some((grid, every)) if frames.len() % every == 0 => {
                (cell_labels(&env.sim().drawn_instances().map_err(sim_err)?, grid), cell_depths(&env.sim().depth().map_err(sim_err)?, grid))
            }
            _ => (vec![], vec![]),
        };
        frames.push(ExpertFrame { frame, cells, depths });
        if decision.action == Action::Stop || env.end().is_some() {
            break;
        }
        refused += !env.step(&decision).map_err(sim_err)?.success as usize;
    }
    Ok((frames, refused))
}

/// Env settings for expert replay: no step or failure limit, so every expert action is sent.
pub fn replay_settings() -> EnvSettings {
    EnvSettings { max_steps: usize::MAX, max_fails: usize::MAX, ..EnvSettings::default() }
}

/// What [`cache_features`] did: trajectories rendered now, and those the simulator could not replay
/// (episode id, error), which are left out rather than stopping the run.
#[derive(Debug, Default)]
pub struct CacheReport {
    pub rendered: usize,
    pub failed: Vec<(String, String)>,
}

/// Features of every episode's trajectory under `dir`, computing and saving those not yet cached
/// (trajectories with more than `max_refused` refused expert actions are reported, not cached).
pub fn cache_features<S: Simulator>(
    env: &mut AlfredEnv<S>,
    backbone: &Backbone,
    episodes: &[Episode],
    dir: &Path,
    max_refused: usize,
    mut progress: impl FnMut(usize, &str),
) -> Result<CacheReport, ReplayError> {
    std::fs::create_dir_all(dir).map_err(|e| DataError::Tensor { path: dir.into(), source: e.into() })?;
    let mut report = CacheReport::default();
    let mut seen = std::collections::HashSet::new();
    for (i, ep) in episodes.iter().enumerate() {
        let key = traj_key(ep);
        progress(i, &key);
        if !seen.insert(key.clone()) || FeatureStore::file_for(dir, &key).exists() {
            continue;
        }
        // Expert frames should show the expert's actions taking effect: a trajectory the simulator
        // refused more than `max_refused` actions of is left out.
        let frames = match replay(env, ep, backbone.config().sight, None) {
            Ok((frames, refused)) if refused <= max_refused => frames,
            Ok((_, refused)) => {
                report.failed.push((ep.id.clone(), format!("the simulator refused {refused} expert actions")));
                continue;
            }
            Err(e @ (ReplayError::Sim { .. } | ReplayError::Plan { .. })) => {
                report.failed.push((ep.id.clone(), e.to_string()));
                continue;
            }
            Err(e) => return Err(e),
        };
        let refs: Vec<&Frame> = frames.iter().map(|f| &f.frame).collect();
        FeatureStore::save_one(dir, &key, &featurise(backbone, &refs, ep)?)?;
        report.rendered += 1;
    }
    Ok(report)
}

/// The frozen backbone's features of an episode's frames, `(T, cells, channels)`.
pub fn featurise(backbone: &Backbone, frames: &[&Frame], episode: &Episode) -> Result<candle_core::Tensor, ReplayError> {
    let bb_err = |source| ReplayError::Backbone { episode: episode.id.clone(), source };
    let parts = frames.chunks(32).map(|c| backbone.features(c)).collect::<candle_core::Result<Vec<_>>>().map_err(bb_err)?;
    candle_core::Tensor::cat(&parts, 0).map_err(bb_err)
}

/// E.T.'s extractor check (`model_util.test_extractor`): the features computed live for an episode's
/// first frame against its cached row 0; returns the largest absolute difference.
pub fn parity<S: Simulator>(env: &mut AlfredEnv<S>, backbone: &Backbone, episode: &Episode, dir: &Path) -> Result<f32, ReplayError> {
    let sim_err = |source| ReplayError::Sim { episode: episode.id.clone(), source };
    let bb_err = |source| ReplayError::Backbone { episode: episode.id.clone(), source };
    env.reset(episode).map_err(sim_err)?;
    let frame = env.observe(Some(backbone.config().sight)).map_err(sim_err)?.frame.cloned().expect("a sight renders the frame");
    let live = backbone.features(&[&frame]).map_err(bb_err)?.get(0).map_err(bb_err)?;
    let cached = FeatureStore::load_one(dir, &traj_key(episode))?;
    let cached = cached.get(0).and_then(|t| t.to_dtype(candle_core::DType::F32)).map_err(bb_err)?;
    (live - cached).and_then(|d| d.abs()?.max_all()?.to_scalar::<f32>()).map_err(bb_err)
}
