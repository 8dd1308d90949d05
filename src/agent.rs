//! The agent interface: what an agent sees ([`Observation`]) and decides
//! ([`Decision`], with a [`Target`] for interactions), and the [`Policy`] trait
//! every agent implements. `env`, `eval` and every policy build on it.
//!
//! A policy is reset on an [`Episode`] (language, and for the expert the plan),
//! then asked for one [`Decision`] per step from an [`Observation`] (frame +
//! metadata). How a decision's target becomes an objectId is `env`'s job.

use crate::episode::Episode;
use crate::sim::{Frame, InstanceMap, Metadata};
use crate::timing::Timing;
use crate::vocab::Action;

/// A binary interaction mask over the frame, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Mask {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<bool>,
}

impl Mask {
    /// Decodes ALFRED's run-length mask ([start, length] pairs over the row-major image).
    pub fn from_rle(runs: &[[u64; 2]], width: usize, height: usize) -> Mask {
        let mut pixels = vec![false; width * height];
        for &[start, len] in runs {
            let (s, e) = (start as usize, (start + len) as usize);
            for p in pixels.iter_mut().take(e.min(width * height)).skip(s) {
                *p = true;
            }
        }
        Mask { width, height, pixels }
    }

    /// A filled box [x1, y1, x2, y2] (inclusive), clipped to the frame.
    pub fn from_bbox(bbox: [usize; 4], width: usize, height: usize) -> Mask {
        let mut pixels = vec![false; width * height];
        for y in bbox[1]..=bbox[3].min(height.saturating_sub(1)) {
            for x in bbox[0]..=bbox[2].min(width.saturating_sub(1)) {
                pixels[y * width + x] = true;
            }
        }
        Mask { width, height, pixels }
    }

    /// The object's pixels in an instance segmentation, what a perfect detector would give for it
    /// (empty when the frame hides it).
    pub fn of_instance(map: &InstanceMap, object_id: &str) -> Mask {
        let k = map.label_of(object_id).map(|k| k as u32);
        let pixels = map.labels.iter().map(|&l| Some(l) == k).collect();
        Mask { width: map.width, height: map.height, pixels }
    }

    pub fn count(&self) -> usize {
        self.pixels.iter().filter(|&&p| p).count()
    }

    /// Mean (x, y) of the set pixels.
    pub fn centroid(&self) -> Option<(f64, f64)> {
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
        for (i, _) in self.pixels.iter().enumerate().filter(|(_, &p)| p) {
            sx += (i % self.width) as f64;
            sy += (i / self.width) as f64;
            n += 1;
        }
        (n > 0).then(|| (sx / n as f64, sy / n as f64))
    }
}

/// What an interaction acts on.
#[derive(Debug, Clone, PartialEq)]
pub enum Target {
    /// A pixel mask, resolved by IoU over the instance segmentation (ALFRED's va_interact).
    Mask(Mask),
    /// An object class name from `vocab.json` `object_classes`, resolved by the env's
    /// [`crate::env::InstanceRule`].
    Class(String),
    /// That instance's pixels in the current frame, as a perfect detector would mask it, resolved by IoU
    /// like any mask: the mask ceiling (an instance the frame hides gives an empty mask).
    InstanceMask(String),
    /// An exact THOR objectId (expert replay).
    ObjectId(String),
}

/// One step's choice.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    pub action: Action,
    /// Required for interactions, ignored otherwise.
    pub target: Option<Target>,
    /// The policy's ranking of actions, best first (may be empty). E.T.'s
    /// obstruction fix picks whichever rotation ranks higher here.
    pub top_k: Vec<Action>,
}

impl Decision {
    pub fn new(action: Action, target: Option<Target>) -> Decision {
        Decision { action, target, top_k: Vec::new() }
    }
}

/// What a policy's frames show.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sight {
    /// The simulator's RGB render.
    #[default]
    Rgb,
    /// Ground truth a perfect detector would give: each pixel's object class and depth, from the simulator's
    /// instance segmentation and depth ([`crate::vision::oracle_frame`]). It bounds what better vision can buy.
    Oracle,
}

/// What a policy sees at step `t`.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    /// Steps taken so far in this episode.
    pub t: usize,
    /// The current frame, as the policy's [`Policy::sight`] asks; `None` when it needs none.
    pub frame: Option<&'a Frame>,
    pub metadata: &'a Metadata,
    /// The previous executed action and whether THOR accepted it.
    pub last_action: Option<Action>,
    pub last_success: bool,
}

/// A policy failed to produce a decision (bad checkpoint, model error...).
#[derive(Debug, Clone, thiserror::Error)]
#[error("policy: {0}")]
pub struct PolicyError(pub String);

/// An agent: reset per episode, one decision per step.
pub trait Policy {
    /// Short name recorded in results (e.g. "expert", "random", a checkpoint path).
    fn name(&self) -> String;
    fn reset(&mut self, episode: &Episode) -> Result<(), PolicyError>;
    fn act(&mut self, obs: &Observation<'_>) -> Result<Decision, PolicyError>;
    /// What `act` reads in `obs.frame`; `None`: frames are never rendered.
    fn sight(&self) -> Option<Sight> {
        Some(Sight::Rgb)
    }
    /// Running total of the time `act` spent featurising frames (`Timing::backbone`; zero without a backbone).
    fn timing(&self) -> Timing {
        Timing::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rle_mask_decodes_runs_row_major() {
        let m = Mask::from_rle(&[[1, 2], [5, 1]], 3, 2);
        assert_eq!(m.pixels, [false, true, true, false, false, true]);
        assert_eq!(m.count(), 3);
        assert_eq!(m.centroid(), Some(((1.0 + 2.0 + 2.0) / 3.0, 1.0 / 3.0)));
        let b = Mask::from_bbox([1, 0, 5, 0], 3, 2);
        assert_eq!(b.pixels, [false, true, true, false, false, false]);
    }
}
