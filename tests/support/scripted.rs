//! A policy that plays fixed actions, then stops: its state is the number of steps it has seen, as E.T.'s
//! history is. It asks for no frame.

use etclip::agent::{Decision, Observation, Policy, PolicyError, Sight};
use etclip::episode::Episode;
use etclip::vocab::Action;

pub struct Scripted(pub Vec<Action>, pub usize);

impl Policy for Scripted {
    fn name(&self) -> String {
        "scripted".into()
    }
    fn reset(&mut self, _: &Episode) -> Result<(), PolicyError> {
        self.1 = 0;
        Ok(())
    }
    fn act(&mut self, _: &Observation<'_>) -> Result<Decision, PolicyError> {
        self.1 += 1;
        Ok(Decision::new(self.0.get(self.1 - 1).copied().unwrap_or(Action::Stop), None))
    }
    fn sight(&self) -> Option<Sight> {
        None
    }
}
