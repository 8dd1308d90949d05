//! Uniformly random actions with random visible-class targets: a floor for
//! every metric. Seeded, so runs repeat; stop is never chosen (episodes end
//! at the step or failure limit).

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::agent::{Decision, Observation, Policy, PolicyError, Sight, Target};
use crate::episode::Episode;
use crate::vocab::{vocab, Action};

pub struct RandomPolicy {
    seed: u64,
    rng: StdRng,
}

impl RandomPolicy {
    pub fn new(seed: u64) -> RandomPolicy {
        RandomPolicy {
            seed,
            rng: StdRng::seed_from_u64(seed),
        }
    }
}

impl Policy for RandomPolicy {
    fn name(&self) -> String {
        "random".into()
    }

    /// Reseeds from the episode id, so each episode's actions do not depend on run order.
    fn reset(&mut self, episode: &Episode) -> Result<(), PolicyError> {
        let h = episode.id.bytes().fold(0xcbf29ce484222325u64, |h, b| {
            (h ^ b as u64).wrapping_mul(0x100000001b3)
        });
        self.rng = StdRng::seed_from_u64(self.seed ^ h);
        Ok(())
    }

    fn act(&mut self, _obs: &Observation<'_>) -> Result<Decision, PolicyError> {
        let actions = &Action::ALL[..Action::ALL.len() - 1];
        let action = actions[self.rng.random_range(0..actions.len())];
        let target = action.is_interaction().then(|| {
            let classes = &vocab().object_classes[1..];
            Target::Class(classes[self.rng.random_range(0..classes.len())].clone())
        });
        Ok(Decision::new(action, target))
    }

    fn sight(&self) -> Option<Sight> {
        None
    }
}
