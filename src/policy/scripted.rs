//! A scripted agent that walks and picks up what it sees: the Rust twin of
//! `examples/agents/scripted.py`, step for step. It is the built-in the
//! outside-agent adapters are checked and benchmarked against: the same
//! decisions through `py:` or a socket must give the same results.
//!
//! Each step: stop once a pickup succeeded or after `max_steps`; every
//! `every`-th step pick up whatever is at the centre of the view (a point
//! target); otherwise move ahead, turning left after a blocked move.

use crate::agent::{Decision, Mask, Observation, Policy, PolicyError, Target};
use crate::episode::Episode;
use crate::vocab::Action;

/// `--policy-arg every=N` and `max_steps=N`, as the Python agent's constructor takes them.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ScriptedPolicy {
    pub every: usize,
    pub max_steps: usize,
}

impl Default for ScriptedPolicy {
    fn default() -> ScriptedPolicy {
        ScriptedPolicy { every: 4, max_steps: 40 }
    }
}

impl ScriptedPolicy {
    /// The agent with its constructor arguments: the defaults, then `args` (every, max_steps).
    pub fn with_args(args: &[(String, serde_json::Value)]) -> Result<ScriptedPolicy, String> {
        let mut p = ScriptedPolicy::default();
        for (k, v) in args {
            let n = v.as_u64().filter(|&n| n > 0).ok_or_else(|| format!("--policy-arg {k}={v}: want a whole number above 0"))? as usize;
            match k.as_str() {
                "every" => p.every = n,
                "max_steps" => p.max_steps = n,
                _ => return Err(format!("--policy-arg {k}: the scripted agent takes every and max_steps")),
            }
        }
        Ok(p)
    }
}

impl Policy for ScriptedPolicy {
    fn name(&self) -> String {
        "scripted".into()
    }

    fn reset(&mut self, _episode: &Episode) -> Result<(), PolicyError> {
        Ok(())
    }

    fn act(&mut self, obs: &Observation<'_>) -> Result<Decision, PolicyError> {
        let frame = obs.frame.ok_or_else(|| PolicyError("scripted: no frame".into()))?;
        let action = if (obs.last_action == Some(Action::PickupObject) && obs.last_success) || obs.t >= self.max_steps {
            Action::Stop
        } else if obs.t % self.every == self.every - 1 {
            let (x, y) = (frame.width / 2, frame.height / 2);
            let centre = Mask::from_bbox([x, y, x, y], frame.width, frame.height);
            return Ok(Decision::new(Action::PickupObject, Some(Target::Mask(centre))));
        } else if obs.last_action == Some(Action::MoveAhead) && !obs.last_success {
            Action::RotateLeft
        } else {
            Action::MoveAhead
        };
        Ok(Decision::new(action, None))
    }
}
