//! Failed moves for training. ALFRED's experts never walk into anything, so a policy trained on them
//! alone has never seen a blocked MoveAhead (the same frame again) and, in closed loop, keeps pushing:
//! most of its episodes end on the 10th failed action. Before an expert step whose pose faces an
//! unreachable cell, [`inject`] inserts a MoveAhead that fails there: the frame repeats, the move is an
//! input but not a target, and the step after it is the expert's own action.

use std::collections::{HashMap, HashSet};

use crate::episode::Episode;
use crate::gen::layout;
use crate::gen::nav::ahead;
use crate::gen::scene::{to_cell, Cell};
use crate::gen::FloorPlan;
use crate::nn::Rng;
use crate::sim::{SimError, Simulator};
use crate::train::data::Sample;
use crate::vocab::Action;

/// Per expert frame (T = N + 1): whether MoveAhead from the expert's pose there would be blocked, by
/// dead reckoning from the start pose on the floor plan's reachable grid (as the simulators move).
pub fn blocked_ahead(episode: &Episode, reachable: &HashSet<Cell>) -> Vec<bool> {
    let init = &episode.traj.scene.init_action;
    let (mut cell, mut rot) = (to_cell(init.x, init.z), init.rotation.round() as i32);
    let low = episode.traj.plan.as_ref().map_or(&[][..], |p| &p.low_actions[..]);
    let mut blocked = Vec::with_capacity(low.len() + 1);
    for step in low.iter().map(|l| Action::from_name(&l.discrete_action.action)).chain([None]) {
        // Off the 90-degree grid nothing is known: such poses are never marked.
        blocked.push(rot.rem_euclid(90) == 0 && !reachable.contains(&ahead(cell, rot)));
        match step {
            Some(Action::MoveAhead) => cell = ahead(cell, rot),
            Some(Action::RotateLeft) => rot -= 90,
            Some(Action::RotateRight) => rot += 90,
            _ => {}
        }
    }
    blocked
}

/// Sets each sample's `blocked` from its episode, reading every floor plan's reachable grid from the
/// simulator once; returns how many blocked frames were found.
pub fn mark_blocked<S: Simulator>(sim: &mut S, episodes: &[Episode], samples: &mut [Sample]) -> Result<usize, SimError> {
    let by_id: HashMap<&str, &Episode> = episodes.iter().map(|e| (e.id.as_str(), e)).collect();
    let (mut layouts, mut grids) = (layout::Cache::default(), HashMap::<String, HashSet<Cell>>::new());
    let mut found = 0;
    for s in samples {
        let Some(ep) = by_id.get(s.id.as_str()) else { continue };
        let scene = &ep.traj.scene;
        if !grids.contains_key(&scene.floor_plan) {
            let fp = FloorPlan { name: scene.floor_plan.clone(), num: scene.scene_num as u32 };
            let cells = layouts.get(sim, &fp)?.cells.iter().copied().collect();
            grids.insert(fp.name, cells);
        }
        s.blocked = blocked_ahead(ep, &grids[&scene.floor_plan]);
        found += s.blocked.iter().filter(|&&b| b).count();
    }
    Ok(found)
}

/// A copy of `sample` with a failed MoveAhead before each blocked step, each with probability `rate`.
pub fn inject(sample: &Sample, rate: f32, rng: &mut Rng) -> Sample {
    // (source step, injected) per output step; an injected move shows the frame of the step it precedes.
    let steps: Vec<(usize, bool)> = (0..sample.steps())
        .flat_map(|t| {
            let fail = sample.blocked.get(t).copied().unwrap_or(false) && rng.uniform() < rate;
            fail.then_some((t, true)).into_iter().chain([(t, false)])
        })
        .collect();
    let move_ahead = Action::MoveAhead.vocab_index() as u32;
    Sample {
        id: sample.id.clone(),
        traj_key: sample.traj_key.clone(),
        lang: sample.lang.clone(),
        actions: steps.iter().map(|&(t, inj)| if inj { move_ahead } else { sample.actions[t] }).collect(),
        objects: steps.iter().map(|&(t, inj)| if inj { None } else { sample.objects[t] }).collect(),
        progress: steps.iter().map(|&(t, _)| sample.progress[t]).collect(),
        subgoal: steps.iter().map(|&(t, _)| sample.subgoal[t]).collect(),
        frames: steps.iter().map(|&(t, _)| sample.frames[t]).collect(),
        supervised: steps.iter().map(|&(t, inj)| !inj && sample.supervised[t]).collect(),
        blocked: sample.blocked.clone(),
    }
}
