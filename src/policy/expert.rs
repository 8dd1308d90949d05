//! Expert replay: the episode's `plan.low_actions` as decisions with objectId
//! targets, then stop. Reads no frames.

use crate::agent::{Decision, Observation, Policy, PolicyError, Sight, Target};
use crate::episode::Episode;
use crate::vocab::Action;

#[derive(Default)]
pub struct ExpertPolicy {
    plan: Vec<Decision>,
    next: usize,
}

impl ExpertPolicy {
    pub fn new() -> ExpertPolicy {
        ExpertPolicy::default()
    }

    /// The decisions of the plan read at the last reset (the stop not included).
    pub fn plan(&self) -> &[Decision] {
        &self.plan
    }
}

impl Policy for ExpertPolicy {
    fn name(&self) -> String {
        "expert".into()
    }

    fn reset(&mut self, episode: &Episode) -> Result<(), PolicyError> {
        let plan = episode.traj.plan.as_ref().ok_or_else(|| {
            PolicyError(format!(
                "{}: field `plan`: missing (expert replay needs a plan)",
                episode.path.display()
            ))
        })?;
        self.plan = plan
            .low_actions
            .iter()
            .enumerate()
            .map(|(i, a)| {
                let field = |f: &str| {
                    format!(
                        "{}: field `plan.low_actions[{i}].{f}`",
                        episode.path.display()
                    )
                };
                let action = a.discrete_action.typed().ok_or_else(|| {
                    PolicyError(format!(
                        "{}: unknown action {:?}",
                        field("discrete_action.action"),
                        a.discrete_action.action
                    ))
                })?;
                let target = if action.is_interaction() {
                    let id = match action {
                        Action::PutObject => a.api_action.receptacle_object_id(),
                        _ => a.api_action.object_id(),
                    };
                    let key = if action == Action::PutObject {
                        "receptacleObjectId"
                    } else {
                        "objectId"
                    };
                    Some(Target::ObjectId(
                        id.ok_or_else(|| {
                            PolicyError(format!("{}: missing", field(&format!("api_action.{key}"))))
                        })?
                        .to_string(),
                    ))
                } else {
                    None
                };
                Ok(Decision::new(action, target))
            })
            .collect::<Result<_, PolicyError>>()?;
        self.next = 0;
        Ok(())
    }

    fn act(&mut self, _obs: &Observation<'_>) -> Result<Decision, PolicyError> {
        let d = self
            .plan
            .get(self.next)
            .cloned()
            .unwrap_or_else(|| Decision::new(Action::Stop, None));
        self.next += 1;
        Ok(d)
    }

    fn sight(&self) -> Option<Sight> {
        None
    }
}
