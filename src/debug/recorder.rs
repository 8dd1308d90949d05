//! Turns the runner's steps into trace records (`--trace DIR`): the frame a decision was made on, the
//! resolved object's instance mask, the outcome, goal conditions and subgoal so far.

use std::path::Path;
use std::sync::Arc;

use crate::agent::{Decision, Sight, Target};
use crate::env::{type_of, AlfredEnv, EnvSettings, StepRecord as EnvStep};
use crate::episode::{Episode, TrajData};
use crate::eval::EpisodeResult;
use crate::sim::{Frame, InstanceMap, SimError, Simulator};
use crate::trace::{self, Choice, EndRecord, EpisodeRecord, Image, Progress, TargetSource, TraceError, TraceWriter};

/// What the agent saw before a step, kept until the step is recorded.
pub struct Before {
    pub frame: Frame,
    pub instances: InstanceMap,
}

impl Before {
    /// The current frame and instance segmentation (rendering them if the policy did not need them).
    pub fn capture<S: Simulator>(env: &mut AlfredEnv<S>) -> Result<Before, SimError> {
        let frame = env.observe(Some(Sight::Rgb))?.frame.expect("a sight renders the frame").clone();
        let instances = env.sim().instances()?;
        Ok(Before { frame, instances })
    }

    pub fn frame_image(&self) -> Image {
        Image::rgb(self.frame.width as u32, self.frame.height as u32, self.frame.rgb.clone())
    }

    /// The instance mask of one object, if it is in view.
    pub fn object_mask(&self, object_id: &str) -> Option<Image> {
        let m = &self.instances;
        let pixels: Vec<bool> = m.labels.iter().map(|&l| m.ids[l as usize].as_deref() == Some(object_id)).collect();
        pixels.contains(&true).then(|| Image::from_mask(m.width as u32, m.height as u32, &pixels))
    }

    /// The instance segmentation in false colours (a fixed colour per objectId, black for no object).
    pub fn instance_image(&self) -> Image {
        let m = &self.instances;
        let colours: Vec<[u8; 3]> = m
            .ids
            .iter()
            .map(|id| match id {
                None => [0, 0, 0],
                Some(id) => {
                    let h = id.bytes().fold(0x811c9dc5u32, |h, b| (h ^ b as u32).wrapping_mul(0x01000193));
                    [(h >> 16) as u8 | 0x40, (h >> 8) as u8 | 0x40, h as u8 | 0x40]
                }
            })
            .collect();
        let data = m.labels.iter().flat_map(|&l| colours[l as usize]).collect();
        Image::rgb(m.width as u32, m.height as u32, data)
    }
}

/// The episode as a trace stores it, and back: `replay` rebuilds it from the trace alone.
pub fn episode_value(episode: &Episode) -> serde_json::Value {
    serde_json::json!({"id": episode.id, "repeat_idx": episode.repeat_idx, "path": episode.path, "traj": &*episode.traj})
}

pub fn episode_from_value(v: &serde_json::Value) -> Result<Episode, String> {
    let field = |k: &str| v.get(k).ok_or_else(|| format!("field `episode.{k}`: missing"));
    let traj: TrajData = serde_json::from_value(field("traj")?.clone()).map_err(|e| format!("field `episode.traj`: {e}"))?;
    let repeat_idx = field("repeat_idx")?.as_u64().ok_or("field `episode.repeat_idx`: not a number")? as usize;
    if repeat_idx >= traj.turk_annotations.anns.len() {
        return Err(format!("field `episode.repeat_idx`: {repeat_idx}, but the trajectory has {} annotations", traj.turk_annotations.anns.len()));
    }
    Ok(Episode {
        id: field("id")?.as_str().ok_or("field `episode.id`: not a string")?.to_string(),
        repeat_idx,
        path: field("path")?.as_str().unwrap_or_default().into(),
        traj: Arc::new(traj),
    })
}

/// Writes one episode's trace, step by step.
pub struct Recorder {
    writer: TraceWriter,
    steps: Vec<trace::StepRecord>,
}

impl Recorder {
    /// Starts the trace of `episode` in `dir`.
    pub fn create(dir: &Path, episode: &Episode, backend: &str, policy: &str, settings: &EnvSettings) -> Result<Recorder, TraceError> {
        let record = EpisodeRecord {
            format: trace::FORMAT,
            episode_id: episode.id.clone(),
            task_type: episode.task_type().map(|t| t.name().to_string()),
            goal: episode.goal().to_string(),
            instructions: episode.instructions().to_vec(),
            scene: episode.traj.scene.floor_plan.clone(),
            backend: backend.to_string(),
            policy: policy.to_string(),
            settings: serde_json::to_value(settings).unwrap_or_default(),
            episode: episode_value(episode),
        };
        Ok(Recorder { writer: TraceWriter::create(dir, &record)?, steps: Vec::new() })
    }

    /// Records one executed step.
    pub fn step(&mut self, before: &Before, decision: &Decision, rec: &EnvStep, goals: Progress, subgoal: usize, manual: bool) -> Result<(), TraceError> {
        let (object_class, target_source, target_mask) = match &decision.target {
            Some(_) if !rec.action.is_interaction() => (None, None, None),
            None => (None, None, None),
            Some(Target::Class(c)) => (Some(c.clone()), Some(TargetSource::Class), None),
            Some(Target::ObjectId(id)) => (Some(type_of(id).to_string()), Some(TargetSource::ObjectId), None),
            Some(Target::InstanceMask(id)) => (Some(type_of(id).to_string()), Some(TargetSource::InstanceMask), None),
            Some(Target::Mask(m)) => {
                let class = rec.object_id.as_deref().map(|id| type_of(id).to_string());
                (class, Some(TargetSource::Mask), Some(Image::from_mask(m.width as u32, m.height as u32, &m.pixels)))
            }
        };
        let record = trace::StepRecord {
            step: rec.t,
            action: rec.action.name().to_string(),
            rewritten_from: (rec.decided != rec.action).then(|| rec.decided.name().to_string()),
            manual,
            object_class,
            object_id: rec.object_id.clone(),
            target_source,
            success: rec.success,
            error: rec.error.clone(),
            goals,
            subgoal,
            top_k: decision.top_k.iter().map(|a| Choice { action: a.name().to_string(), object: None, prob: None }).collect(),
            frame: None,
            mask: None,
            target_mask: None,
        };
        let mask = rec.object_id.as_deref().and_then(|id| before.object_mask(id));
        let written = self.writer.step(record, Some(&before.frame_image()), mask.as_ref(), target_mask.as_ref())?;
        self.steps.push(written);
        Ok(())
    }

    /// Forgets every step from `step` on (the debugger went back).
    pub fn rewind(&mut self, step: usize) -> Result<(), TraceError> {
        self.steps.truncate(step);
        self.writer.rewind(&self.steps)
    }

    /// Writes the end record.
    pub fn end(&mut self, result: &EpisodeResult) -> Result<(), TraceError> {
        let reason = match (&result.error, result.end) {
            (Some(e), _) => e.clone(),
            (None, Some(end)) => serde_json::to_value(end).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default(),
            (None, None) => "unfinished".into(),
        };
        self.writer.end(EndRecord {
            success: result.score.success,
            goals: Progress { completed: result.score.completed, total: result.score.total },
            steps: result.decisions,
            fails: result.fails,
            reason,
        })
    }
}
