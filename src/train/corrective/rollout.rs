//! One corrective trajectory: the expert's plan replayed on the simulator with perturbed navigation.
//! Inside a GotoLocation subgoal, a [`Perturb`] may send another action in place of the expert's; the
//! expert then plans again from the pose it is left in to the pose the subgoal ended in (cell, yaw,
//! horizon) on the floor plan's reachable grid, so the interactions that follow act from the pose they
//! were planned for. The rollout is scored by the env's own goal conditions.

use std::collections::VecDeque;
use std::ops::Range;

use crate::agent::{Decision, Observation, Policy, PolicyError, Sight, Target};
use crate::env::AlfredEnv;
use crate::episode::Episode;
use crate::gen::nav::{self, Paths, HORIZON_MAX, HORIZON_MIN, HORIZON_STEP};
use crate::gen::scene::{Cell, Pose};
use crate::nn::Rng;
use crate::policy::ExpertPolicy;
use crate::score::{goal_conditions, Goal};
use crate::sim::{Frame, Simulator};
use crate::train::frames::ReplayError;
use crate::vocab::{object_id_class, Action};

/// The navigation actions, the only ones a perturbation sends.
pub const NAVIGATION: [Action; 5] = [Action::MoveAhead, Action::RotateLeft, Action::RotateRight, Action::LookUp, Action::LookDown];

/// Decisions one navigation subgoal may take before the rollout is given up (ALFRED's longest
/// GotoLocation is well under 100 low actions).
const MAX_SEGMENT_STEPS: usize = 400;

/// One step of a corrective trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Step {
    pub action: Action,
    /// Object class index of an interaction.
    pub object: Option<u32>,
    /// The subgoal (`high_idx`) the step belongs to.
    pub high_idx: usize,
    /// Sent by the perturbation, not the expert: an input, never a target.
    pub perturbed: bool,
}

/// A corrective trajectory: one frame before each step (the last step is `Stop`).
#[derive(Debug, Clone, Default)]
pub struct Trajectory {
    pub steps: Vec<Step>,
    pub frames: Vec<Frame>,
}

/// A subgoal's slice of the plan; navigation subgoals keep the pose the expert ended them in.
#[derive(Debug, Clone)]
struct Segment {
    steps: Range<usize>,
    nav_end: Option<Pose>,
}

/// The expert's plan as subgoal segments, read once per trajectory by replaying it unperturbed.
#[derive(Debug, Clone)]
pub struct ExpertPlan {
    decisions: Vec<Decision>,
    objects: Vec<Option<u32>>,
    high_idx: Vec<usize>,
    segments: Vec<Segment>,
    stop_high_idx: usize,
    goal: Goal,
}

fn plan_err(episode: &Episode, message: impl std::fmt::Display) -> ReplayError {
    ReplayError::Plan { episode: episode.id.clone(), message: message.to_string() }
}

/// Whether the env's goal conditions of the episode all hold now.
fn task_done<S: Simulator>(env: &AlfredEnv<S>, goal: &Goal) -> bool {
    goal_conditions(goal, env.metadata(), env.states()).satisfied()
}

impl ExpertPlan {
    /// Replays the plan without frames to find where each navigation subgoal ends. `Ok(Err(reason))`
    /// when the unperturbed expert does not complete the task on this simulator.
    pub fn read<S: Simulator>(env: &mut AlfredEnv<S>, episode: &Episode) -> Result<Result<ExpertPlan, String>, ReplayError> {
        let sim_err = |source| ReplayError::Sim { episode: episode.id.clone(), source };
        let plan = episode.traj.plan.as_ref().ok_or_else(|| plan_err(episode, "no plan (test split?)"))?;
        let goal = Goal::from_traj(&episode.traj).ok_or_else(|| plan_err(episode, "no task type or pddl_params to score"))?;
        let mut expert = ExpertPolicy::new();
        expert.reset(episode).map_err(|e| plan_err(episode, e))?;
        let decisions = expert.plan().to_vec();
        let objects = decisions
            .iter()
            .enumerate()
            .map(|(i, d)| match &d.target {
                Some(Target::ObjectId(id)) => object_id_class(id)
                    .map(|c| Some(c as u32))
                    .ok_or_else(|| plan_err(episode, format!("field `plan.low_actions[{i}]`: {id:?} is not one of the 82 object classes"))),
                _ => Ok(None),
            })
            .collect::<Result<Vec<_>, _>>()?;
        let high_idx: Vec<usize> = plan.low_actions.iter().map(|l| l.high_idx).collect();
        let is_nav = |h: usize| plan.high_pddl.iter().find(|p| p.high_idx == h).is_some_and(|p| p.discrete_action.action == "GotoLocation");

        env.reset(episode).map_err(sim_err)?;
        let mut poses = Vec::with_capacity(decisions.len());
        for d in &decisions {
            env.step(d).map_err(sim_err)?;
            poses.push(Pose::of(env.metadata()));
        }
        if !task_done(env, &goal) {
            return Ok(Err("the unperturbed expert does not complete the task".into()));
        }
        let mut segments: Vec<Segment> = Vec::new();
        for i in 0..decisions.len() {
            match segments.last_mut() {
                Some(s) if high_idx[s.steps.start] == high_idx[i] => s.steps.end = i + 1,
                _ => segments.push(Segment { steps: i..i + 1, nav_end: None }),
            }
        }
        for s in &mut segments {
            let nav_only = decisions[s.steps.clone()].iter().all(|d| NAVIGATION.contains(&d.action));
            if is_nav(high_idx[s.steps.start]) && nav_only {
                s.nav_end = Some(poses[s.steps.end - 1]);
            }
        }
        let stop_high_idx = plan.high_pddl.last().map_or(0, |h| h.high_idx);
        Ok(Ok(ExpertPlan { decisions, objects, high_idx, segments, stop_high_idx, goal }))
    }

    /// Low-level actions of the plan.
    pub fn len(&self) -> usize {
        self.decisions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.decisions.is_empty()
    }
}

/// What may replace the expert's next navigation action.
pub trait Perturb {
    fn reset(&mut self, episode: &Episode) -> Result<(), PolicyError>;
    /// Called before every step with the expert's next action (`navigating`: inside a GotoLocation,
    /// the only place a perturbation is sent); returns the action to send instead, if any.
    /// Every observation has its frame: the rollout renders each one for its features.
    fn perturb(&mut self, obs: &Observation<'_>, expert: Action, navigating: bool, rng: &mut Rng) -> Result<Option<Action>, PolicyError>;
}

/// DART's noise: with chance `chance` per navigation step, a navigation action other than the expert's
/// (a look past THOR's horizon limits is never drawn), uniformly.
pub struct Noise {
    pub chance: f32,
}

impl Perturb for Noise {
    fn reset(&mut self, _: &Episode) -> Result<(), PolicyError> {
        Ok(())
    }

    fn perturb(&mut self, obs: &Observation<'_>, expert: Action, navigating: bool, rng: &mut Rng) -> Result<Option<Action>, PolicyError> {
        if !navigating || rng.uniform() >= self.chance {
            return Ok(None);
        }
        let horizon = Pose::of(obs.metadata).horizon;
        let wrong: Vec<Action> = NAVIGATION
            .into_iter()
            .filter(|&a| a != expert)
            .filter(|&a| match a {
                Action::LookUp => horizon - HORIZON_STEP >= HORIZON_MIN,
                Action::LookDown => horizon + HORIZON_STEP <= HORIZON_MAX,
                _ => true,
            })
            .collect();
        Ok(Some(wrong[rng.below(wrong.len())]))
    }
}

/// DAgger: a learner policy sees every step (its history is the rollout's own) and, inside
/// navigation, with chance `beta` per step its action is sent, when it is a navigation action other
/// than the expert's; the expert then recovers as from noise. Interactions stay the expert's, so the
/// objects the task needs are never lost.
pub struct Learner {
    pub policy: Box<dyn Policy>,
    pub beta: f32,
}

impl Perturb for Learner {
    fn reset(&mut self, episode: &Episode) -> Result<(), PolicyError> {
        self.policy.reset(episode)
    }

    fn perturb(&mut self, obs: &Observation<'_>, expert: Action, navigating: bool, rng: &mut Rng) -> Result<Option<Action>, PolicyError> {
        let own = self.policy.act(obs)?.action;
        if !navigating || rng.uniform() >= self.beta {
            return Ok(None);
        }
        Ok((own != expert && NAVIGATION.contains(&own)).then_some(own))
    }
}

/// The expert's way from `from` to `to`: back to the horizon `walk` it walked at (undoing a perturbed
/// look at once), the shortest route on the grid, then the horizon steps at the end, as the planner
/// orders them. `None` if `to` cannot be reached.
pub fn recovery(cells: &[Cell], from: Pose, to: Pose, walk: i32) -> Option<Vec<Action>> {
    let route = Paths::from(cells, from)?.route(to.cell, to.rot)?;
    let moves = nav::look(from.horizon, walk).into_iter().chain(route).chain(nav::look(walk, to.horizon));
    Some(moves.map(|m| Action::from_name(m.discrete()).expect("navigation moves are actions")).collect())
}

/// How a rollout ended.
#[derive(Debug)]
pub enum Rollout {
    Complete(Trajectory),
    /// Dropped: why the task was not completed.
    Failed(String),
}

/// Replays `plan` with `perturb` acting in its navigation subgoals; `cells` is the floor plan's
/// reachable grid. The env should not end episodes early (see [`crate::train::frames::replay_settings`]).
pub fn rollout<S: Simulator>(
    env: &mut AlfredEnv<S>,
    episode: &Episode,
    plan: &ExpertPlan,
    cells: &[Cell],
    perturb: &mut dyn Perturb,
    rng: &mut Rng,
    sight: Sight,
) -> Result<Rollout, ReplayError> {
    let sim_err = |source| ReplayError::Sim { episode: episode.id.clone(), source };
    let policy_err = |e: PolicyError| plan_err(episode, e);
    perturb.reset(episode).map_err(policy_err)?;
    env.reset(episode).map_err(sim_err)?;
    let mut out = Trajectory::default();
    let mut first_refusal: Option<String> = None;
    // Observes, asks the perturbation, sends the expert's decision or the perturbed action; returns
    // whether the step was perturbed.
    let mut send = |env: &mut AlfredEnv<S>, out: &mut Trajectory, i: Option<usize>, expert: &Decision, high_idx: usize, navigating: bool| {
        let obs = env.observe(Some(sight)).map_err(sim_err)?;
        out.frames.push(obs.frame.cloned().expect("a sight renders the frame"));
        let perturbed = perturb.perturb(&obs, expert.action, navigating, rng).map_err(policy_err)?;
        let decision = perturbed.map_or_else(|| expert.clone(), |a| Decision::new(a, None));
        let object = if perturbed.is_none() { i.and_then(|i| plan.objects[i]) } else { None };
        out.steps.push(Step { action: decision.action, object, high_idx, perturbed: perturbed.is_some() });
        let rec = env.step(&decision).map_err(sim_err)?;
        if !rec.success && perturbed.is_none() && first_refusal.is_none() {
            first_refusal = Some(format!("step {} {} refused: {}", rec.t, rec.action, rec.error));
        }
        Ok::<bool, ReplayError>(perturbed.is_some())
    };
    for seg in &plan.segments {
        let high_idx = plan.high_idx[seg.steps.start];
        let Some(end) = seg.nav_end else {
            for i in seg.steps.clone() {
                send(env, &mut out, Some(i), &plan.decisions[i], high_idx, false)?;
            }
            continue;
        };
        // The expert's own moves until a perturbation, then recoveries planned from the live pose.
        let mut queue: VecDeque<Action> = seg.steps.clone().map(|i| plan.decisions[i].action).collect();
        let mut taken = 0;
        loop {
            let pose = Pose::of(env.metadata());
            let Some(&next) = queue.front() else {
                if pose == end {
                    break;
                }
                // a recovery move the simulator refused: plan again from where the agent stands
                queue = recovery(cells, pose, end, pose.horizon).ok_or_else(|| plan_err(episode, format!("no route from {pose:?} to {end:?}")))?.into();
                if queue.is_empty() {
                    return Ok(Rollout::Failed(format!("subgoal {high_idx}: stuck at {pose:?}, short of {end:?}")));
                }
                continue;
            };
            taken += 1;
            if taken > MAX_SEGMENT_STEPS {
                return Ok(Rollout::Failed(format!("subgoal {high_idx}: {end:?} not reached in {MAX_SEGMENT_STEPS} steps")));
            }
            if send(env, &mut out, None, &Decision::new(next, None), high_idx, true)? {
                let now = Pose::of(env.metadata());
                match recovery(cells, now, end, pose.horizon) {
                    Some(r) => queue = r.into(),
                    None => return Ok(Rollout::Failed(format!("subgoal {high_idx}: no route from {now:?} to {end:?}"))),
                }
            } else {
                queue.pop_front();
            }
        }
    }
    let obs = env.observe(Some(sight)).map_err(sim_err)?;
    out.frames.push(obs.frame.cloned().expect("a sight renders the frame"));
    out.steps.push(Step { action: Action::Stop, object: None, high_idx: plan.stop_high_idx, perturbed: false });
    env.step(&Decision::new(Action::Stop, None)).map_err(sim_err)?;
    if !task_done(env, &plan.goal) {
        let why = first_refusal.unwrap_or_else(|| "goal conditions not met".into());
        return Ok(Rollout::Failed(format!("task not completed: {why}")));
    }
    Ok(Rollout::Complete(out))
}
