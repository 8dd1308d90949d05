//! The debugger on the stub simulator: a scripted session through every command ends with eval's outcome,
//! `back` restores an identical state, a step taken over is still shown to the policy, a trace replays
//! without difference, and an edited trace is caught at the edited step.
//!
//! Episodes: the embedded `episodes/` when it has any, else ALFRED valid_seen (ALFRED_ROOT or
//! ../shared/alfred); skips with a plain message when neither is there.

use std::path::{Path, PathBuf};
use std::process::Command;

use etclip::agent::{self, Policy};
use etclip::debug::command::parse;
use etclip::debug::replay::{replay, replay_settings};
use etclip::debug::Stepper;
use etclip::env::{AlfredEnv, EnvSettings};
use etclip::episode::Episode;
use etclip::eval::EpisodeResult;
use etclip::loader::{self, default_alfred_root, Source};
use etclip::policy::{self, ExpertTargets, PolicySpec};
use etclip::sim::{Backend, PySim, SimConfig};
use etclip::trace::Trace;
use etclip::vocab::Action;

#[path = "support/cli.rs"]
mod cli;
#[path = "support/scripted.rs"]
mod scripted;
use scripted::Scripted;

const REPO: &str = env!("CARGO_MANIFEST_DIR");
/// A valid_seen episode (121 expert steps, a heat task with slicing) used when no embedded episodes exist.
const ALFRED_EPISODE: &str = "pick_heat_then_place_in_recep-PotatoSliced-None-SinkBasin-13/trial_T20190909_115736_122556:1";

/// An episode to debug, as listed from its traj_data file alone (how `--file` finds it for debug and eval).
fn episode() -> Option<Episode> {
    let embedded = Path::new(REPO).join("episodes");
    let path = match loader::list(&Source::Dir { dir: embedded, split: None }).ok().and_then(|refs| refs.into_iter().next()) {
        Some(r) => r.path,
        None => {
            let root = default_alfred_root(Path::new(REPO))?;
            let (task, _) = ALFRED_EPISODE.split_once(':').unwrap();
            root.join("data/json_2.1.0/valid_seen").join(task).join("traj_data.json")
        }
    };
    let r = loader::list(&Source::File(path)).unwrap().into_iter().last().unwrap();
    Some(r.load(&mut None).unwrap())
}

macro_rules! episode_or_skip {
    () => {
        match episode() {
            Some(e) => e,
            None => {
                eprintln!("skipping: no embedded episodes and no ALFRED data (set ALFRED_ROOT)");
                return;
            }
        }
    };
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("etclip-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A stub simulator and a policy for one stepper.
fn parts(spec: &PolicySpec) -> (AlfredEnv<PySim>, Box<dyn Policy>) {
    let sim = PySim::start(&SimConfig::new(Backend::Stub)).unwrap();
    (AlfredEnv::new(sim, EnvSettings::default()), policy::build(spec).unwrap())
}

fn run(s: &mut Stepper<'_, PySim>, line: &str) -> String {
    s.command(parse(line).unwrap().unwrap()).unwrap_or_else(|e| panic!("{line}: {e}")).unwrap_or_default()
}

fn etclip(args: &[&str], stdin: &str) -> String {
    let out = cli::etclip(args, stdin);
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "etclip {args:?} failed:\n{text}\n{}", String::from_utf8_lossy(&out.stderr));
    text
}

/// The parts of a result that say how the episode went (not when or how fast).
fn outcome(r: &EpisodeResult) -> serde_json::Value {
    let mut v = serde_json::to_value(r).unwrap();
    v.as_object_mut().unwrap().remove("wall_s");
    v
}

/// Every command from a script on stdin, for the expert (which finishes) and the random policy (which
/// fails its way to max_fails); the session's result line equals eval's line for the same episode.
#[test]
fn scripted_session_through_every_command_ends_with_evals_outcome() {
    let episode = episode_or_skip!();
    let file = episode.path.display().to_string();
    let dir = temp_dir("debug-session");
    for policy in ["expert", "random"] {
        let frame = dir.join(format!("{policy}-frame"));
        let script = format!(
            "help\nshow settings\nshow goals\nshow subgoal\nstep\nstep 2\nshow objects\nshow objects all\nshow inventory\n\
             act RotateLeft_90\nact PickupObject Apple\nback 2\nstep\nback\nuntil-subgoal\nframe {}\nrun\nshow goals\nquit\n",
            frame.display()
        );
        let session = etclip(&["debug", "--policy", policy, "--file", &file, &episode.id], &script);
        assert!(!session.contains("error:"), "{policy} session reported an error:\n{session}");
        assert!(frame.with_file_name(format!("{policy}-frame.png")).exists() && frame.with_file_name(format!("{policy}-frame_instances.png")).exists());
        let line = session.lines().find_map(|l| l.strip_prefix("result ")).unwrap_or_else(|| panic!("no result line:\n{session}"));
        let debugged: EpisodeResult = serde_json::from_str(line).unwrap();

        let out = dir.join(format!("{policy}-eval"));
        etclip(&["eval", "--file", &file, "--policy", policy, "--out", &out.display().to_string(), "--quiet"], "");
        let results = std::fs::read_to_string(out.join("results.jsonl")).unwrap();
        let evaluated: EpisodeResult = results
            .lines()
            .map(|l| serde_json::from_str::<EpisodeResult>(l).unwrap())
            .find(|r| r.id == episode.id)
            .unwrap();
        assert_eq!(outcome(&debugged), outcome(&evaluated), "{policy}: debugger and eval disagree");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn back_returns_to_an_identical_state() {
    let episode = episode_or_skip!();
    for spec in [PolicySpec::Expert(ExpertTargets::Id), PolicySpec::Random { seed: 3 }] {
        let (mut env, mut policy) = parts(&spec);
        let mut s = Stepper::new(&mut env, policy.as_mut(), episode.clone(), None).unwrap();
        let start = s.state();
        run(&mut s, "step 7");
        let at7 = s.state();
        run(&mut s, "step 4");
        run(&mut s, "act LookDown_15");
        run(&mut s, "back 5");
        assert_eq!(s.state(), at7, "{spec:?}: back 5 from step 12 differs from step 7");
        // The policy's own state came back too: the next steps are what they were.
        run(&mut s, "step 4");
        let at11 = s.state();
        run(&mut s, "back 4");
        run(&mut s, "step 4");
        assert_eq!(s.state(), at11, "{spec:?}: stepping again after back differs");
        run(&mut s, "back 11");
        assert_eq!(s.state(), start, "{spec:?}: back to step 0 differs from the start");
    }
}

/// Neighbouring answers differ, so a policy that missed a step answers differently after it.
const LOOKS: [Action; 6] = [Action::RotateLeft, Action::LookDown, Action::RotateLeft, Action::LookUp, Action::RotateRight, Action::LookDown];

/// The policy sees a step the user took over (E.T.'s history holds it): taking over with the policy's own
/// action leaves the episode, and the policy's next steps, as they were.
#[test]
fn a_step_taken_over_is_still_shown_to_the_policy() {
    let episode = episode_or_skip!();
    let (mut env, _) = parts(&PolicySpec::Expert(ExpertTargets::Id));
    let mut policy = Scripted(LOOKS.to_vec(), 0);
    let mut s = Stepper::new(&mut env, &mut policy, episode.clone(), None).unwrap();
    run(&mut s, "step 6");
    let at6 = s.state();
    run(&mut s, "back 4");
    let manual = run(&mut s, "act RotateLeft_90");
    assert!(manual.contains("[manual; the policy chose RotateLeft_90]"), "{manual}");
    run(&mut s, "step 3");
    assert_eq!(s.state(), at6, "taking over step 2 with the policy's own action changed the episode");
    // `back` over a manual step asks the policy there too.
    run(&mut s, "back 3");
    run(&mut s, "step 3");
    assert_eq!(s.state(), at6, "back over a manual step lost the policy's place");
}

/// The expert's actions with a pixel-mask target (the lower half of the frame) for every interaction, so
/// traces hold policy masks that replay must resolve again.
struct MaskedExpert(policy::ExpertPolicy);

impl Policy for MaskedExpert {
    fn name(&self) -> String {
        "masked-expert".into()
    }
    fn reset(&mut self, e: &Episode) -> Result<(), agent::PolicyError> {
        self.0.reset(e)
    }
    fn act(&mut self, obs: &agent::Observation<'_>) -> Result<agent::Decision, agent::PolicyError> {
        let mut d = self.0.act(obs)?;
        if d.target.is_some() {
            d.target = Some(agent::Target::Mask(agent::Mask::from_bbox([0, 150, 299, 299], 300, 300)));
        }
        Ok(d)
    }
}

#[test]
fn trace_replays_on_the_stub_without_difference_and_edits_are_caught() {
    let episode = episode_or_skip!();
    let dir = temp_dir("debug-replay");
    let masked: Box<dyn Policy> = Box::new(MaskedExpert(policy::ExpertPolicy::new()));
    let policies = [("expert", parts(&PolicySpec::Expert(ExpertTargets::Id)).1), ("random", parts(&PolicySpec::Random { seed: 1 }).1), ("masked", masked)];
    for (name, mut policy) in policies {
        let trace_dir = dir.join(name);
        let (mut env, _) = parts(&PolicySpec::Expert(ExpertTargets::Id));
        let mut s = Stepper::new(&mut env, policy.as_mut(), episode.clone(), Some((&trace_dir, "stub"))).unwrap();
        run(&mut s, "step 3");
        run(&mut s, "back 2");
        run(&mut s, "run");
        let result = s.result().expect("the episode ended").clone();
        drop(s);

        let trace = Trace::load(&trace_dir).unwrap();
        assert_eq!(trace.steps.len(), result.decisions, "{name}: one record per step, the undone ones dropped");
        let end = trace.end.as_ref().expect("end record");
        assert_eq!((end.success, end.goals.completed, end.fails), (result.score.success, result.score.completed, result.fails));
        assert!(trace.steps.iter().all(|st| st.frame.as_ref().is_some_and(|f| trace.frame_path(f).exists())));
        let frames = std::fs::read_dir(trace_dir.join("frames")).unwrap().count();
        let named = trace.steps.iter().map(|st| 1 + st.mask.is_some() as usize + st.target_mask.is_some() as usize).sum::<usize>();
        assert_eq!(frames, named, "{name}: no frame files left from undone steps");

        let replay_on = |t: &Trace| {
            let sim = PySim::start(&SimConfig::new(Backend::Stub)).unwrap();
            replay(t, &mut AlfredEnv::new(sim, replay_settings(t).unwrap())).unwrap()
        };
        if name == "masked" {
            assert!(trace.steps.iter().any(|st| st.target_mask.is_some()), "mask targets are saved");
        }
        let report = replay_on(&trace);
        assert_eq!(report.difference, None, "{name}: {report}");
        assert_eq!(report.steps, trace.steps.len());

        // Edit step k, the first successful interaction (or step), to have failed: the replay finds step k.
        let k = (trace.steps.iter().position(|st| st.success && st.object_id.is_some()))
            .or_else(|| trace.steps.iter().position(|st| st.success))
            .expect("a step succeeded");
        let text = std::fs::read_to_string(trace_dir.join("trace.jsonl")).unwrap();
        let edited: Vec<String> = text
            .lines()
            .map(|l| {
                let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
                if v["kind"] == "step" && v["step"] == k {
                    v["success"] = false.into();
                    v["error"] = "edited".into();
                }
                v.to_string()
            })
            .collect();
        let edited_dir = dir.join(format!("{name}-edited"));
        std::fs::create_dir_all(edited_dir.join("frames")).unwrap();
        std::fs::write(edited_dir.join("trace.jsonl"), edited.join("\n")).unwrap();
        for f in std::fs::read_dir(trace_dir.join("frames")).unwrap() {
            let f = f.unwrap().path();
            std::fs::copy(&f, edited_dir.join("frames").join(f.file_name().unwrap())).unwrap();
        }
        let report = replay_on(&Trace::load(&edited_dir).unwrap());
        let diff = report.difference.unwrap_or_else(|| panic!("{name}: edit at step {k} not found"));
        assert_eq!(diff.step, k, "{name}: {:?}", diff.fields);
        assert!(diff.fields[0].starts_with("success: trace false"), "{:?}", diff.fields);

        // The CLI says the same, with exit code 1 for a difference.
        let out = Command::new(env!("CARGO_BIN_EXE_etclip")).args(["replay", &edited_dir.display().to_string()]).output().unwrap();
        assert_eq!(out.status.code(), Some(1));
        assert!(String::from_utf8_lossy(&out.stdout).contains(&format!("first difference at step {k}")));
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `eval --trace` gives the results plain `eval` gives, plus one trace per episode that replays cleanly
/// and renders as a page.
#[test]
fn eval_with_trace_matches_eval_and_leaves_replayable_traces() {
    let episode = episode_or_skip!();
    let dir = temp_dir("debug-eval-trace");
    let file = episode.path.display().to_string();
    let eval = |out: &str, trace: Option<&str>| {
        let out = dir.join(out).display().to_string();
        let mut args = vec!["eval", "--file", &file, "--policy", "random", "--out", &out, "--quiet"];
        if let Some(t) = trace {
            args.extend(["--trace", t]);
        }
        etclip(&args, "");
        let text = std::fs::read_to_string(Path::new(&out).join("results.jsonl")).unwrap();
        text.lines().map(|l| outcome(&serde_json::from_str(l).unwrap())).collect::<Vec<_>>()
    };
    let traces = dir.join("traces");
    let traced = eval("traced", Some(&traces.display().to_string()));
    assert_eq!(traced, eval("plain", None), "--trace changed the results");
    for r in &traced {
        let id = r["id"].as_str().unwrap();
        let trace_dir = traces.join(etclip::trace::folder_name(id));
        let out = etclip(&["replay", &trace_dir.display().to_string()], "");
        assert!(out.contains("no difference"), "{id}: {out}");
        let trace = Trace::load(&trace_dir).unwrap();
        assert_eq!(trace.steps.len() as u64, r["decisions"].as_u64().unwrap());
        let page = etclip(&["view", &trace_dir.display().to_string()], "");
        assert!(page.starts_with("wrote ") && trace_dir.join("episode.html").exists());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
