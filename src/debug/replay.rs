//! `etclip replay`: re-executes a trace's steps on a backend and reports the first step whose outcome differs.
//!
//! Each step is sent as it was executed: the executed action (after any obstruction-fix rewrite, which is
//! therefore off here), and the target as the policy gave it (class, objectId, or the saved pixel mask), so
//! target resolution runs again. Outcomes compared per step: success, the resolved objectId, and goal
//! conditions met; error texts are shown but not compared (backends word them differently).

use crate::agent::{Decision, Mask, Target};
use crate::env::{AlfredEnv, EnvSettings};
use crate::score::{goal_conditions, Goal};
use crate::sim::Simulator;
use crate::trace::{Image, StepRecord, TargetSource, Trace};
use crate::vocab::Action;

use super::recorder::episode_from_value;

/// The first step where the replay and the trace disagree.
#[derive(Debug, Clone, PartialEq)]
pub struct Difference {
    pub step: usize,
    /// One line per differing field: "success: trace true, replay false (Object not visible)".
    pub fields: Vec<String>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ReplayReport {
    pub steps: usize,
    pub difference: Option<Difference>,
}

impl std::fmt::Display for ReplayReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.difference {
            None => write!(f, "no difference ({} steps replayed)", self.steps),
            Some(d) => write!(f, "first difference at step {}:\n  {}", d.step, d.fields.join("\n  ")),
        }
    }
}

/// The replay could not run (a malformed trace, a crashed simulator).
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{path}: {msg}")]
    Trace { path: String, msg: String },
    #[error("simulator: {0}")]
    Sim(#[from] crate::sim::SimError),
}

/// The recorded settings, except the obstruction fix (replay sends executed actions).
pub fn replay_settings(trace: &Trace) -> Result<EnvSettings, ReplayError> {
    let settings: EnvSettings = serde_json::from_value(trace.episode.settings.clone()).map_err(|e| ReplayError::Trace {
        path: trace.dir.join(crate::trace::TRACE_FILE).display().to_string(),
        msg: format!("field `settings`: {e}"),
    })?;
    Ok(EnvSettings { obstruction_fix: false, ..settings })
}

/// Replays `trace` on the simulator inside `env` (built with [`replay_settings`]).
pub fn replay<S: Simulator>(trace: &Trace, env: &mut AlfredEnv<S>) -> Result<ReplayReport, ReplayError> {
    let file = trace.dir.join(crate::trace::TRACE_FILE).display().to_string();
    let bad = |msg: String| ReplayError::Trace { path: file.clone(), msg };
    let episode = episode_from_value(&trace.episode.episode).map_err(bad)?;
    let goal = Goal::from_traj(&episode.traj);
    env.reset(&episode)?;
    for s in &trace.steps {
        if let Some(end) = env.end() {
            let fields = vec![format!("the replayed episode already ended ({end:?}); the trace goes on with {}", s.action)];
            return Ok(ReplayReport { steps: s.step, difference: Some(Difference { step: s.step, fields }) });
        }
        let decision = decision(trace, s).map_err(|m| bad(format!("step {}: {m}", s.step)))?;
        let rec = env.step(&decision)?;
        let met = goal.as_ref().map_or(0, |g| goal_conditions(g, env.metadata(), env.states()).met);
        let mut fields = Vec::new();
        if rec.success != s.success {
            let why = |ok: bool, e: &str| if ok { String::new() } else { format!(" ({e})") };
            fields.push(format!("success: trace {}{}, replay {}{}", s.success, why(s.success, &s.error), rec.success, why(rec.success, &rec.error)));
        }
        if rec.object_id != s.object_id {
            fields.push(format!("objectId: trace {:?}, replay {:?}", s.object_id, rec.object_id));
        }
        if met != s.goals.completed {
            fields.push(format!("goal conditions met: trace {}, replay {met}", s.goals.completed));
        }
        if !fields.is_empty() {
            return Ok(ReplayReport { steps: s.step + 1, difference: Some(Difference { step: s.step, fields }) });
        }
    }
    let steps = trace.steps.len();
    if let Some(end) = &trace.end {
        if env.end().is_none() && end.reason != "unfinished" {
            let fields = vec![format!("the trace ended ({}) but the replayed episode goes on", end.reason)];
            return Ok(ReplayReport { steps, difference: Some(Difference { step: steps, fields }) });
        }
    }
    Ok(ReplayReport { steps, difference: None })
}

/// The decision a step record executed.
fn decision(trace: &Trace, s: &StepRecord) -> Result<Decision, String> {
    let action = Action::from_name(&s.action).ok_or_else(|| format!("unknown action {:?}", s.action))?;
    let target = match s.target_source {
        None => None,
        Some(TargetSource::ObjectId) => Some(Target::ObjectId(s.object_id.clone().ok_or("objectId target without object_id")?)),
        Some(TargetSource::InstanceMask) => Some(Target::InstanceMask(
            s.object_id.clone().ok_or("instanceMask target without object_id")?,
        )),
        Some(TargetSource::Class) => Some(Target::Class(s.object_class.clone().ok_or("class target without object_class")?)),
        Some(TargetSource::Mask) => {
            let name = s.target_mask.as_deref().ok_or("mask target without target_mask")?;
            let img = Image::load_png(&trace.frame_path(name)).map_err(|e| e.to_string())?;
            let pixels = img.data.chunks(img.channels as usize).map(|p| p[0] > 127).collect();
            Some(Target::Mask(Mask { width: img.width as usize, height: img.height as usize, pixels }))
        }
    };
    Ok(Decision::new(action, target))
}
