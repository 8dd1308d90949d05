//! Subgoal evaluation, as ALFRED's and E.T.'s `--subgoals`: for each chosen
//! subgoal of an episode, restore the scene, replay the expert's low-level
//! actions up to that subgoal while the policy watches (it is asked at every
//! step, as E.T. teacher-forces its model, and its answer is ignored), then
//! let the policy act until the subgoal completes (success), or it stops, hits
//! max_fails or has taken max_steps steps of its own (failure).
//!
//! Per trial, as ALFRED's `eval_subgoals.py`: L* is the expert's number of
//! low actions of that subgoal, T the policy's steps (the one that completed
//! it included; E.T.'s copy counts one more), and the weighted success
//! s·min(1, L*/T); per subgoal type SR = successes / trials and
//! PLW SR = Σ s·min(1, L*/T)·L* / Σ L*. Completion is `score::SubgoalTracker`'s.
//! One difference: ALFRED gives the policy max_steps steps after the replay,
//! here the replay counts towards max_steps (the env's limit).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::agent::Policy;
use crate::env::AlfredEnv;
use crate::episode::Episode;
use crate::policy::ExpertPolicy;
use crate::score::SubgoalTracker;
use crate::sim::Simulator;
use crate::vocab::vocab;

/// The subgoal types to evaluate (names of `vocab.json` `subgoals`, the final NoOp excluded).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SubgoalSet(pub Vec<String>);

impl SubgoalSet {
    /// `all` or comma-separated names, e.g. `PickupObject,PutObject`.
    pub fn parse(s: &str) -> Result<SubgoalSet, String> {
        let known: Vec<&String> = vocab().subgoals.iter().filter(|n| *n != "NoOp").collect();
        if s == "all" {
            return Ok(SubgoalSet(known.into_iter().cloned().collect()));
        }
        let names = s
            .split(',')
            .map(|n| match known.iter().find(|k| k.eq_ignore_ascii_case(n.trim())) {
                Some(k) => Ok(k.to_string()),
                None => Err(format!(
                    "unknown subgoal {n:?}: want `all` or some of {}",
                    known.iter().map(|k| k.as_str()).collect::<Vec<_>>().join(", ")
                )),
            })
            .collect::<Result<_, _>>()?;
        Ok(SubgoalSet(names))
    }

    fn contains(&self, name: &str) -> bool {
        self.0.iter().any(|n| n == name)
    }
}

/// One subgoal trial of an episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SubgoalTrial {
    /// The subgoal's `high_idx`.
    pub index: usize,
    /// Its type (`high_pddl[..].discrete_action.action`).
    pub subgoal: String,
    pub success: bool,
    /// Decisions the policy took (its stop included).
    pub steps: usize,
    /// L*: the expert's low actions for this subgoal.
    pub path_len_weight: usize,
    /// s·min(1, L*/steps).
    pub s_spl: f64,
    /// Why the expert replay up to the subgoal failed (the trial then fails, as in E.T.).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub replay_failed: Option<String>,
}

/// Runs every chosen subgoal of `episode`. Returns the trials, and the
/// decisions and THOR calls they took in all. `Err`: the episode errored.
pub fn run_subgoals<S: Simulator>(
    env: &mut AlfredEnv<S>,
    policy: &mut dyn Policy,
    episode: &Episode,
    set: &SubgoalSet,
) -> Result<(Vec<SubgoalTrial>, usize, usize), String> {
    let plan = episode.traj.plan.as_ref().ok_or_else(|| {
        format!(
            "{}: field `plan`: missing (subgoal evaluation replays the expert)",
            episode.path.display()
        )
    })?;
    let (mut trials, mut decisions, mut sim_steps) = (Vec::new(), 0, 0);
    for h in plan
        .high_pddl
        .iter()
        .filter(|h| set.contains(&h.discrete_action.action))
    {
        let i = h.high_idx;
        let prefix = plan.low_actions.iter().filter(|a| a.high_idx < i).count();
        let weight = plan.low_actions.iter().filter(|a| a.high_idx == i).count();
        let (success, steps, replay_failed) = run_trial(env, policy, episode, i, prefix)
            .map_err(|e| format!("subgoal {i} ({}): {e}", h.discrete_action.action))?;
        let s_spl = if success {
            (weight as f64 / steps as f64).min(1.0)
        } else {
            0.0
        };
        decisions += env.decisions();
        sim_steps += env.sim_steps();
        trials.push(SubgoalTrial {
            index: i,
            subgoal: h.discrete_action.action.clone(),
            success,
            steps,
            path_len_weight: weight,
            s_spl,
            replay_failed,
        });
    }
    Ok((trials, decisions, sim_steps))
}

/// One trial: the expert's first `prefix` low actions, then the policy on subgoal `index`.
/// Returns (success, the policy's steps, why the replay failed).
fn run_trial<S: Simulator>(
    env: &mut AlfredEnv<S>,
    policy: &mut dyn Policy,
    episode: &Episode,
    index: usize,
    prefix: usize,
) -> Result<(bool, usize, Option<String>), String> {
    let mut teacher = ExpertPolicy::new();
    teacher.reset(episode).map_err(|e| e.to_string())?;
    policy.reset(episode).map_err(|e| e.to_string())?;
    env.reset(episode).map_err(|e| e.to_string())?;
    let sight = policy.sight();
    for t in 0..prefix {
        let obs = env.observe(sight).map_err(|e| e.to_string())?;
        policy.act(&obs).map_err(|e| format!("step {t}: {e}"))?;
        let expert = teacher.act(&obs).map_err(|e| e.to_string())?;
        let rec = env.step(&expert).map_err(|e| format!("step {t}: {e}"))?;
        if !rec.success || env.end().is_some() {
            let why = format!("expert step {t} {}: {}", rec.action, rec.error);
            return Ok((false, 0, Some(why)));
        }
    }
    let mut tracker = SubgoalTracker::new(&episode.traj);
    tracker.start_at(index);
    let mut thor_action = String::new();
    let mut steps = 0;
    while env.end().is_none() && steps < env.settings().max_steps {
        let (_, rec) = super::policy_step(env, policy, sight, &mut Default::default())?;
        steps += 1;
        if let Some(a) = rec.thor.as_ref().and_then(|c| c["action"].as_str()) {
            thor_action = a.to_string();
        }
        tracker.update(&thor_action, env.metadata(), env.states());
        if tracker.progress().0 >= index as isize {
            return Ok((true, steps, None));
        }
    }
    Ok((false, steps, None))
}

/// SR and PLW SR of one subgoal type.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct SubgoalMetrics {
    pub trials: usize,
    pub successes: usize,
    /// Σ L*.
    pub path_len_weight: usize,
    pub sr: f64,
    pub plw_sr: f64,
    #[serde(skip)]
    plw_sum: f64,
}

impl SubgoalMetrics {
    fn add(&mut self, t: &SubgoalTrial) {
        self.trials += 1;
        self.successes += t.success as usize;
        self.path_len_weight += t.path_len_weight;
        self.plw_sum += t.s_spl * t.path_len_weight as f64;
        self.sr = self.successes as f64 / self.trials as f64;
        self.plw_sr = if self.path_len_weight == 0 {
            0.0
        } else {
            self.plw_sum / self.path_len_weight as f64
        };
    }
}

/// Per subgoal type.
pub type SubgoalBreakdown = BTreeMap<String, SubgoalMetrics>;

pub fn add_trials(b: &mut SubgoalBreakdown, trials: &[SubgoalTrial]) {
    for t in trials {
        b.entry(t.subgoal.clone()).or_default().add(t);
    }
}

/// summary.md's table for a subgoal evaluation.
pub fn markdown(b: &SubgoalBreakdown) -> String {
    let mut s = String::from("| subgoal | trials | SR | PLW SR |\n|---|---:|---:|---:|\n");
    for (name, m) in b {
        s += &format!(
            "| {name} | {} | {:.3} ({}/{}) | {:.3} |\n",
            m.trials, m.sr, m.successes, m.trials, m.plw_sr
        );
    }
    s
}
