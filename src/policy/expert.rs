//! Expert replay: the episode's `plan.low_actions` as decisions, then stop. Reads no frames.
//! Its targets are the plan's objectIds, or the ceilings of policies that name less: each target's class
//! as E.T. labels it, or that instance's mask as a perfect detector gives it.

use serde::{Deserialize, Serialize};

use crate::agent::{Decision, Observation, Policy, PolicyError, Sight, Target};
use crate::env::type_of;
use crate::episode::Episode;
use crate::vocab::Action;

/// How the expert names what it interacts with.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ExpertTargets {
    /// The plan's objectIds, used as they are.
    #[default]
    Id,
    /// The objectId's class (its first field: "Sink" for the basin, "Apple" for a slice), E.T.'s label rule
    /// (`load_object_classes`): the ceiling of a policy that names classes.
    Class,
    /// That instance's pixels in the frame, through `va_interact`: the ceiling of a perfect detector.
    Mask,
}

#[derive(Default)]
pub struct ExpertPolicy {
    targets: ExpertTargets,
    plan: Vec<Decision>,
    next: usize,
}

impl ExpertPolicy {
    /// The expert with the plan's objectIds.
    pub fn new() -> ExpertPolicy {
        ExpertPolicy::default()
    }

    pub fn with_targets(targets: ExpertTargets) -> ExpertPolicy {
        ExpertPolicy { targets, ..ExpertPolicy::default() }
    }

    /// The name results record: "expert", "expert-class", "expert-mask".
    pub fn name_for(targets: ExpertTargets) -> String {
        match targets {
            ExpertTargets::Id => "expert".into(),
            ExpertTargets::Class => "expert-class".into(),
            ExpertTargets::Mask => "expert-mask".into(),
        }
    }

    /// The decisions of the plan read at the last reset (the stop not included).
    pub fn plan(&self) -> &[Decision] {
        &self.plan
    }
}

impl Policy for ExpertPolicy {
    fn name(&self) -> String {
        ExpertPolicy::name_for(self.targets)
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
                    let id = id
                        .ok_or_else(|| PolicyError(format!("{}: missing", field(&format!("api_action.{key}")))))?
                        .to_string();
                    Some(match self.targets {
                        ExpertTargets::Id => Target::ObjectId(id),
                        ExpertTargets::Class => Target::Class(type_of(&id).to_string()),
                        ExpertTargets::Mask => Target::InstanceMask(id),
                    })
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
