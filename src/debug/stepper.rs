//! The interactive stepper: one episode, one policy, one command at a time.
//!
//! Steps go through the same calls as `eval` (policy.reset + env.reset, then observe, act, env.step), and the
//! outcome printed at the end is `eval::run_episode`'s own: the decisions taken are run through it once more,
//! so the debugger and eval cannot disagree about an episode. `back` restores the scene and replays the
//! decisions before the step it goes back to. The policy is asked on every step, a taken-over one too (its answer
//! shown, then overridden), so that its internal state (the expert's plan position, E.T.'s history of frames and
//! actions) holds every step the episode took, and `back` asks it again to restore that state.

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::agent::{Decision, Observation, Policy, PolicyError, Sight, Target};
use crate::env::{AlfredEnv, StepRecord};
use crate::episode::Episode;
use crate::eval::{self, EpisodeResult};
use crate::score::{goal_conditions, Goal, SubgoalTracker};
use crate::sim::Simulator;
use crate::trace::{Progress, TraceError};

use super::command::{self, Command, Topic};
use super::recorder::{Before, Recorder};

/// One decision taken, and by whom.
#[derive(Debug, Clone)]
struct Taken {
    decision: Decision,
    manual: bool,
}

pub struct Stepper<'a, S: Simulator> {
    env: &'a mut AlfredEnv<S>,
    policy: &'a mut dyn Policy,
    episode: Episode,
    goal: Option<Goal>,
    subgoals: SubgoalTracker,
    /// The last THOR action sent (what the subgoal tests look at, as in `eval::run_episode`).
    thor_action: String,
    taken: Vec<Taken>,
    recorder: Option<Recorder>,
    /// Set once the episode has ended.
    result: Option<EpisodeResult>,
}

/// Why a command could not complete.
#[derive(Debug, thiserror::Error)]
pub enum StepError {
    #[error("{0}")]
    Policy(#[from] PolicyError),
    #[error("simulator: {0}")]
    Sim(#[from] crate::sim::SimError),
    #[error("trace: {0}")]
    Trace(#[from] TraceError),
    #[error("{0}")]
    Usage(String),
}

impl<'a, S: Simulator> Stepper<'a, S> {
    /// Restores the episode's scene; `trace` = (folder, backend name) writes a trace of the steps there.
    pub fn new(env: &'a mut AlfredEnv<S>, policy: &'a mut dyn Policy, episode: Episode, trace: Option<(&Path, &str)>) -> Result<Stepper<'a, S>, StepError> {
        let recorder = match trace {
            Some((dir, backend)) => Some(Recorder::create(dir, &episode, backend, &policy.name(), env.settings())?),
            None => None,
        };
        let (goal, subgoals) = (Goal::from_traj(&episode.traj), SubgoalTracker::new(&episode.traj));
        let mut s = Stepper { env, policy, episode, goal, subgoals, thor_action: String::new(), taken: Vec::new(), recorder, result: None };
        s.restart()?;
        Ok(s)
    }

    /// Reset as `eval::run_episode` does it: the policy, then the scene.
    fn restart(&mut self) -> Result<(), StepError> {
        self.policy.reset(&self.episode)?;
        self.env.reset(&self.episode)?;
        self.subgoals = SubgoalTracker::new(&self.episode.traj);
        self.thor_action.clear();
        self.result = None;
        Ok(())
    }

    /// Executes a decision in the env and follows the subgoals, as `eval::run_episode` does.
    fn env_step(&mut self, decision: &Decision) -> Result<StepRecord, StepError> {
        let rec = self.env.step(decision)?;
        if let Some(a) = rec.thor.as_ref().and_then(|c| c["action"].as_str()) {
            self.thor_action = a.to_string();
        }
        self.subgoals.update(&self.thor_action, self.env.metadata(), self.env.states());
        Ok(rec)
    }

    /// Index of the current subgoal: the number completed.
    pub fn subgoal(&self) -> usize {
        let (last, count) = self.subgoals.progress();
        ((last + 1) as usize).min(count)
    }

    /// Steps taken so far.
    pub fn t(&self) -> usize {
        self.taken.len()
    }

    /// The outcome, once the episode has ended.
    pub fn result(&self) -> Option<&EpisodeResult> {
        self.result.as_ref()
    }

    pub fn progress(&self) -> Progress {
        match &self.goal {
            Some(g) => {
                let c = goal_conditions(g, self.env.metadata(), self.env.states());
                Progress { completed: c.met, total: c.total }
            }
            None => Progress::default(),
        }
    }

    /// Everything the episode's future depends on, for comparing states (`back` must restore it exactly).
    pub fn state(&self) -> serde_json::Value {
        serde_json::json!({
            "metadata": self.env.metadata(), "states": self.env.states(), "decisions": self.env.decisions(),
            "fails": self.env.fails(), "end": self.env.end(), "subgoal": self.subgoal(), "t": self.t(),
        })
    }

    const ENDED: &'static str = "the episode has ended (back to undo, quit to leave)";

    /// Asks the policy for one decision on the current observation.
    fn decide(&mut self) -> Result<Decision, StepError> {
        let obs: Observation<'_> = self.env.observe(self.policy.sight())?;
        Ok(self.policy.act(&obs)?)
    }

    /// Executes a decision and reports it in one line; `overridden` is the policy's own decision where the user
    /// took over.
    fn execute(&mut self, decision: Decision, overridden: Option<Decision>) -> Result<String, StepError> {
        let manual = overridden.is_some();
        let before = match self.recorder {
            Some(_) => Some(Before::capture(self.env)?),
            None => None,
        };
        let rec = self.env_step(&decision)?;
        let progress = self.progress();
        let subgoal = self.subgoal();
        if let (Some(r), Some(b)) = (&mut self.recorder, &before) {
            r.step(b, &decision, &rec, progress, subgoal, manual)?;
        }
        let target = match &decision.target {
            Some(Target::Class(c)) if rec.action.is_interaction() => format!(" {c}"),
            Some(Target::Mask(_)) if rec.action.is_interaction() => " <mask>".into(),
            Some(Target::InstanceMask(id)) if rec.action.is_interaction() => format!(" <mask of {id}>"),
            _ => String::new(),
        };
        let resolved = rec.object_id.as_ref().map(|id| format!(" -> {id}")).unwrap_or_default();
        let rewritten = if rec.decided != rec.action { format!(" (policy chose {})", rec.decided) } else { String::new() };
        let who = overridden.map(|d| format!(" [manual; the policy chose {}]", d.action)).unwrap_or_default();
        let outcome = if rec.success { "ok".to_string() } else { format!("FAILED: {}", rec.error) };
        let mut line = format!(
            "step {}: {}{target}{resolved}{rewritten}{who}  {outcome}  goals {}/{}  subgoal {}",
            rec.t, rec.action, progress.completed, progress.total, subgoal
        );
        self.taken.push(Taken { decision, manual });
        if self.env.end().is_some() {
            line.push('\n');
            line.push_str(&self.finish()?);
        }
        Ok(line)
    }

    /// The episode ended: get eval's outcome for the decisions taken, and report it.
    fn finish(&mut self) -> Result<String, StepError> {
        let state = self.state();
        let start = Instant::now();
        let mut replay = Replay { name: self.policy.name(), decisions: self.taken.iter().map(|t| t.decision.clone()).collect(), next: 0 };
        let result = eval::run_episode(self.env, &mut replay, &self.episode, &mut ()).map_err(StepError::Usage)?;
        let result = EpisodeResult { wall_s: start.elapsed().as_secs_f64(), ..result };
        let mut text = String::new();
        if state != self.state() {
            text.push_str("note: eval's run of the same decisions ended in a different state (is the simulator deterministic?)\n");
        }
        if let Some(r) = &mut self.recorder {
            r.end(&result)?;
        }
        let end = serde_json::to_value(result.end).unwrap_or_default();
        text += &format!(
            "episode ended ({}): {}, goal conditions {}/{}, {} steps, {} failed actions\nresult {}",
            end.as_str().unwrap_or("?"),
            if result.score.success { "success" } else { "failure" },
            result.score.completed,
            result.score.total,
            result.decisions,
            result.fails,
            serde_json::to_string(&result).expect("results serialise"),
        );
        self.result = Some(result);
        Ok(text)
    }

    /// Closes the trace of an episode that could not go on (its errored result, as eval records it).
    pub fn abort(&mut self, result: &EpisodeResult) -> Result<(), StepError> {
        if let Some(r) = &mut self.recorder {
            r.end(result)?;
        }
        Ok(())
    }

    /// Lets the policy take up to `n` steps, or until `stop_when` says so after a step.
    fn policy_steps(&mut self, n: usize, mut stop_when: impl FnMut(&Self) -> bool) -> Result<String, StepError> {
        if self.env.end().is_some() {
            return Ok(Self::ENDED.into());
        }
        let mut lines = Vec::new();
        for _ in 0..n {
            let d = self.decide()?;
            lines.push(self.execute(d, None)?);
            if self.env.end().is_some() || stop_when(self) {
                break;
            }
        }
        Ok(lines.join("\n"))
    }

    /// Undoes `n` steps: restore the scene and replay the decisions before them.
    fn back(&mut self, n: usize) -> Result<String, StepError> {
        if n == 0 || self.taken.is_empty() {
            return Err(StepError::Usage("nothing to undo".into()));
        }
        let keep = self.taken.len().saturating_sub(n);
        let replay: Vec<Taken> = self.taken.drain(..).take(keep).collect();
        self.restart()?;
        if let Some(r) = &mut self.recorder {
            r.rewind(keep)?;
        }
        let mut notes = Vec::new();
        for t in replay {
            let again = self.decide()?;
            if !t.manual && again != t.decision {
                notes.push(format!("note: the policy now decides {} at step {} (was {}); replaying the original", again.action, self.t(), t.decision.action));
            }
            self.env_step(&t.decision)?;
            self.taken.push(t);
        }
        let p = self.progress();
        notes.push(format!("back at step {} (goals {}/{}, subgoal {})", self.t(), p.completed, p.total, self.subgoal()));
        Ok(notes.join("\n"))
    }

    fn show(&mut self, topic: Topic) -> String {
        let meta = self.env.metadata();
        match topic {
            Topic::Objects { all } => {
                let mut lines = vec![format!("{:<52} {:>6}  state", "objectId", "dist")];
                for o in meta.objects.iter().filter(|o| all || o.visible) {
                    let mut state = Vec::new();
                    let flags = [
                        (meta.held() == Some(o.object_id.as_str()), "held"),
                        (o.visible && all, "visible"), (o.openable && o.is_open, "open"), (o.openable && !o.is_open, "closed"),
                        (o.toggleable && o.is_toggled, "on"), (o.is_sliced, "sliced"), (o.dirtyable && o.is_dirty, "dirty"),
                        (o.pickupable, "pickupable"),
                    ];
                    state.extend(flags.iter().filter(|(on, _)| *on).map(|(_, n)| n.to_string()));
                    let states = self.env.states();
                    for (set, name) in [(&states.cleaned, "cleaned"), (&states.heated, "heated"), (&states.cooled, "cooled")] {
                        if set.contains(&o.object_id) {
                            state.push(name.into());
                        }
                    }
                    if let Some(c) = o.contents().filter(|c| !c.is_empty()) {
                        state.push(format!("holds [{}]", c.join(", ")));
                    }
                    lines.push(format!("{:<52} {:>6.2}  {}", o.object_id, o.distance, state.join(" ")));
                }
                if lines.len() == 1 {
                    lines.push("(no visible objects)".into());
                }
                lines.join("\n")
            }
            Topic::Inventory => match meta.inventory_objects.first() {
                Some(o) => format!("holding {}", o.object_id),
                None => "holding nothing".into(),
            },
            Topic::Goals => {
                let p = self.progress();
                let goal = match &self.goal {
                    Some(g) => format!("{} (object {}, parent {}, toggle {}, movable receptacle {})", g.task_type.name(), g.object, or_dash(&g.parent), or_dash(&g.toggle), or_dash(&g.mrecep)),
                    None => "no goal to score (no task_type / pddl_params)".into(),
                };
                format!("goal: {}\ntask: {goal}\ngoal conditions met: {}/{}", self.episode.goal(), p.completed, p.total)
            }
            Topic::Subgoal => {
                let i = self.subgoal();
                let plan = self.episode.traj.plan.as_ref().and_then(|p| p.high_pddl.get(i));
                let what = plan.map(|h| format!("{} {}", h.discrete_action.action, h.discrete_action.args.join(" "))).unwrap_or_else(|| "(all done)".into());
                let said = self.episode.instructions().get(i).map(String::as_str).unwrap_or("-");
                format!("subgoal {i} of {}: {what}\ninstruction: {said}", self.subgoals.progress().1)
            }
            Topic::Settings => format!(
                "policy {}\n{}",
                self.policy.name(),
                serde_json::to_string_pretty(self.env.settings()).unwrap_or_default()
            ),
        }
    }

    /// Saves the current frame and instance segmentation.
    fn save_frame(&mut self, prefix: Option<String>) -> Result<String, StepError> {
        let prefix = PathBuf::from(prefix.unwrap_or_else(|| format!("frame_{:04}", self.t())));
        let before = Before::capture(self.env)?;
        let rgb = prefix.with_file_name(format!("{}.png", file_stem(&prefix)));
        let inst = prefix.with_file_name(format!("{}_instances.png", file_stem(&prefix)));
        before.frame_image().save_png(&rgb)?;
        before.instance_image().save_png(&inst)?;
        Ok(format!("saved {} and {}", rgb.display(), inst.display()))
    }

    /// Runs one command; `Ok(None)` means quit.
    pub fn command(&mut self, cmd: Command) -> Result<Option<String>, StepError> {
        Ok(Some(match cmd {
            Command::Step(n) => self.policy_steps(n, |_| false)?,
            Command::Run => self.policy_steps(usize::MAX, |_| false)?,
            Command::UntilSubgoal => {
                let start = self.subgoal();
                self.policy_steps(usize::MAX, move |s| s.subgoal() != start)?
            }
            Command::Act(..) if self.env.end().is_some() => return Err(StepError::Usage(Self::ENDED.into())),
            Command::Act(action, target) => {
                let chosen = self.decide()?;
                self.execute(Decision::new(action, target), Some(chosen))?
            }
            Command::Back(n) => self.back(n)?,
            Command::Show(topic) => self.show(topic),
            Command::Frame(prefix) => self.save_frame(prefix)?,
            Command::Help => command::HELP.to_string(),
            Command::Quit => return Ok(None),
        }))
    }

    /// Reads commands until `quit` or the end of input. Bad commands and refused steps are reported and the
    /// session goes on. With `prompt` (a terminal) a prompt is shown before each command; without (a script),
    /// each command is echoed as `> command` so the output reads as a log.
    pub fn session(&mut self, input: impl BufRead, out: &mut dyn Write, prompt: bool) -> std::io::Result<()> {
        let p = self.progress();
        writeln!(out, "episode {} ({})\ngoal: {}\nstep 0, goals {}/{}; type help for commands", self.episode.id, self.episode.traj.scene.floor_plan, self.episode.goal(), p.completed, p.total)?;
        let mut lines = input.lines();
        loop {
            if prompt {
                write!(out, "(etclip {}) ", self.t())?;
                out.flush()?;
            }
            let Some(line) = lines.next().transpose()? else {
                if prompt {
                    // End of input (Ctrl-D) at the prompt: what follows starts its own line.
                    writeln!(out)?;
                }
                break;
            };
            if !prompt && !line.split('#').next().unwrap_or("").trim().is_empty() {
                writeln!(out, "> {}", line.trim())?;
            }
            let cmd = match command::parse(&line) {
                Ok(Some(c)) => c,
                Ok(None) => continue,
                Err(e) => {
                    writeln!(out, "error: {e}")?;
                    continue;
                }
            };
            match self.command(cmd) {
                Ok(Some(text)) => writeln!(out, "{text}")?,
                Ok(None) => break,
                Err(e) => writeln!(out, "error: {e}")?,
            }
        }
        if self.result.is_none() {
            writeln!(out, "left at step {} (the episode did not end)", self.t())?;
        }
        Ok(())
    }
}

fn or_dash(s: &str) -> &str {
    if s.is_empty() { "-" } else { s }
}

fn file_stem(p: &Path) -> String {
    p.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "frame".into())
}

/// Plays back fixed decisions through `eval::run_episode`, under the original policy's name.
struct Replay {
    name: String,
    decisions: Vec<Decision>,
    next: usize,
}

impl Policy for Replay {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn reset(&mut self, _: &Episode) -> Result<(), PolicyError> {
        self.next = 0;
        Ok(())
    }
    fn act(&mut self, _: &Observation<'_>) -> Result<Decision, PolicyError> {
        let d = self.decisions.get(self.next).cloned().ok_or_else(|| PolicyError("replay ran past the decisions taken".into()))?;
        self.next += 1;
        Ok(d)
    }
    fn sight(&self) -> Option<Sight> {
        None
    }
}
