//! Loading, the closed loop and the run's files: malformed episodes become
//! errored results naming file and field, ALFRED splits list and parse in
//! full, the embedded Python has numpy, the stub replays real expert files.
//! Tests that need ALFRED data read ALFRED_ROOT (else ../shared/alfred) and
//! skip with a message when neither exists.

use std::path::{Path, PathBuf};

use etclip::env::{AlfredEnv, EnvSettings};
use etclip::eval::{run_eval, EpisodeResult, InProcess, Status};
use etclip::loader::{self, default_alfred_root, EpisodeRef, Source};
use etclip::policy::{ExpertPolicy, ExpertTargets};
use etclip::report::{read_results, ResultsFile, Summary};
use etclip::sim::{Backend, InstanceMap, Metadata, PySim, SimConfig};
use etclip::sim::fake::FakeSim;
use etclip::vocab::Action;

#[path = "support/scripted.rs"]
mod scripted;
use scripted::Scripted;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn alfred() -> Option<PathBuf> {
    let r = default_alfred_root(&repo());
    if r.is_none() {
        eprintln!("skipped: no ALFRED data (set ALFRED_ROOT or provide ../shared/alfred)");
    }
    r
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("etclip-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const GOOD: &str = r#"{"task_id":"t","task_type":"pick_and_place_simple",
  "pddl_params":{"object_target":"Apple","parent_target":"Sink","mrecep_target":"","toggle_target":"","object_sliced":false},
  "scene":{"floor_plan":"ProcFloorPlan1","scene_num":1,"init_action":{"action":"TeleportFull","x":0,"y":0.9,"z":0,"rotation":0,"horizon":30,"rotateOnTeleport":true},
  "object_poses":[],"object_toggles":[],"dirty_and_empty":false},
  "plan":{"high_pddl":[],"low_actions":[{"high_idx":0,"api_action":{"action":"RotateLeft","forceAction":true},"discrete_action":{"action":"RotateLeft_90","args":{}}}]},
  "turk_annotations":{"anns":[{"task_desc":"a","high_descs":["a"]},{"task_desc":"b","high_descs":["b"]}]}}"#;

fn fake() -> FakeSim {
    let instances = InstanceMap {
        width: 2,
        height: 2,
        labels: vec![0; 4],
        ids: vec![None],
    };
    FakeSim::new(Metadata::default(), instances, Box::new(|_, _| true))
}

fn run_all(refs: &[EpisodeRef]) -> Vec<EpisodeResult> {
    struct Collect(Vec<EpisodeResult>);
    impl etclip::eval::Reporter for Collect {
        fn on_result(
            &mut self,
            r: &EpisodeResult,
            _: &etclip::metrics::Breakdown,
        ) -> std::io::Result<()> {
            self.0.push(r.clone());
            Ok(())
        }
    }
    let mut runner = InProcess::new(
        AlfredEnv::new(fake(), EnvSettings::default()),
        Box::new(ExpertPolicy::new()),
    );
    let mut c = Collect(Vec::new());
    let tally = run_eval(refs, &mut runner, &mut c, &[]).unwrap();
    assert_eq!(tally.episodes, refs.len());
    c.0
}

#[test]
fn malformed_episode_is_an_errored_result_naming_file_and_field() {
    let d = temp_dir("malformed");
    for (name, text) in [
        ("a_good", GOOD.to_string()),
        (
            "b_bad",
            GOOD.replace(r#""scene_num":1"#, r#""scene_num":"x""#),
        ),
        ("c_broken", "{".into()),
    ] {
        std::fs::create_dir_all(d.join(name)).unwrap();
        std::fs::write(d.join(name).join("traj_data.json"), text).unwrap();
    }
    let refs = loader::list(&Source::Dir {
        dir: d.clone(),
        split: None,
    })
    .unwrap();
    let ids: Vec<&str> = refs.iter().map(|r| r.id.as_str()).collect();
    assert_eq!(ids, ["a_good:0", "a_good:1", "b_bad:0", "c_broken:0"]);
    let results = run_all(&refs);
    assert_eq!(results.len(), 4, "no episode is dropped");
    assert!(results[0].status == Status::Ok && results[1].status == Status::Ok);
    let bad = &results[2];
    assert_eq!(bad.status, Status::Error);
    let msg = bad.error.as_deref().unwrap();
    assert!(
        msg.contains("b_bad/traj_data.json") && msg.contains("scene.scene_num"),
        "{msg}"
    );
    assert_eq!(results[3].status, Status::Error);
    assert!(results[3]
        .error
        .as_deref()
        .unwrap()
        .contains("c_broken/traj_data.json"));

    // The summary counts them as failures and lists them.
    let mut tally = etclip::eval::Tally::default();
    results.iter().for_each(|r| tally.add(r));
    let s = Summary::new(&tally, 1.0, serde_json::json!({}));
    assert_eq!((s.episodes, s.errors), (4, 2));
    assert_eq!(s.sr, 0.0); // the fake world never satisfies the goal
    assert!(s.markdown().contains("b_bad:0"));
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn results_file_appends_and_reads_back_for_resume() {
    let d = temp_dir("resume");
    std::fs::create_dir_all(d.join("t")).unwrap();
    std::fs::write(d.join("t/traj_data.json"), GOOD).unwrap();
    let refs = loader::list(&Source::File(d.join("t/traj_data.json"))).unwrap();
    assert_eq!(refs.len(), 2);
    let results = run_all(&refs);
    let out = d.join("out");
    let mut f = ResultsFile::open(&out).unwrap();
    use etclip::eval::Reporter;
    for r in &results {
        f.on_result(r, &Default::default()).unwrap();
    }
    let back = read_results(&out).unwrap();
    assert_eq!(back.len(), 2);
    assert_eq!(back[1].id, "t:1");
    assert_eq!(back[1].env["max_steps"], 1000);
    assert_eq!(
        back[1].expert_prefix,
        Some(2),
        "the expert's one action, then stop"
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn expert_prefix_counts_the_decisions_before_the_policy_leaves_the_plan() {
    let d = temp_dir("prefix");
    std::fs::write(d.join("traj_data.json"), GOOD).unwrap();
    let r = &loader::list(&Source::File(d.join("traj_data.json"))).unwrap()[0];
    for (script, prefix) in [
        (vec![Action::RotateRight], 0),
        (
            vec![Action::RotateLeft, Action::RotateRight, Action::RotateLeft],
            1,
        ),
        (vec![Action::RotateLeft], 2),
    ] {
        let mut runner = InProcess::new(
            AlfredEnv::new(fake(), EnvSettings::default()),
            Box::new(Scripted(script.clone(), 0)),
        );
        assert_eq!(
            runner.run_one(r, &mut ()).expert_prefix,
            Some(prefix),
            "{script:?}"
        );
    }
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn folder_split_file_selects_entries() {
    let d = temp_dir("split");
    std::fs::create_dir_all(d.join("x/trial_1")).unwrap();
    std::fs::write(d.join("x/trial_1/traj_data.json"), GOOD).unwrap();
    std::fs::write(
        d.join("splits.json"),
        r#"{"train":[{"task":"x/trial_1","repeat_idx":1}],"valid_seen":[]}"#,
    )
    .unwrap();
    let refs = loader::list(&Source::Dir {
        dir: d.clone(),
        split: Some("train".into()),
    })
    .unwrap();
    assert_eq!(refs.len(), 1);
    assert_eq!(refs[0].id, "x/trial_1:1");
    assert!(refs[0].load(&mut None).is_ok());
    let e = loader::list(&Source::Dir {
        dir: d.clone(),
        split: Some("nope".into()),
    })
    .unwrap_err();
    assert!(e.to_string().contains("valid_seen"), "{e}");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn alfred_valid_splits_list_and_parse_completely() {
    let Some(root) = alfred() else { return };
    for (split, n) in [("valid_seen", 820), ("valid_unseen", 821)] {
        let refs = loader::list(&Source::AlfredRoot {
            root: root.clone(),
            split: split.into(),
        })
        .unwrap();
        assert_eq!(refs.len(), n, "{split}");
        let mut cache = None;
        for r in &refs {
            let e = r.load(&mut cache).unwrap_or_else(|e| panic!("{e}"));
            assert!(e.traj.task_type.is_some() && e.traj.plan.is_some());
        }
        assert!(refs[0].id.ends_with(":0") && refs[0].id.contains("/trial_T"));
    }
}

#[test]
fn test_splits_parse_without_task_type_or_plan() {
    let Some(root) = alfred() else { return };
    let refs = loader::list(&Source::AlfredRoot {
        root,
        split: "tests_unseen".into(),
    })
    .unwrap();
    assert_eq!(refs.len(), 1529);
    let mut cache = None;
    for r in refs.iter().take(60) {
        let e = r.load(&mut cache).unwrap_or_else(|e| panic!("{e}"));
        assert!(e.traj.task_type.is_none() && e.traj.plan.is_none());
    }
}

fn full_samples(root: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    for task in std::fs::read_dir(root.join("full_samples/valid_seen")).unwrap() {
        for trial in std::fs::read_dir(task.unwrap().path()).unwrap() {
            files.push(trial.unwrap().path().join("traj_data.json"));
        }
    }
    files.sort();
    files
}

#[test]
fn full_files_with_images_and_masks_parse() {
    let Some(root) = alfred() else { return };
    let files = full_samples(&root);
    assert_eq!(files.len(), 7);
    for f in files {
        let e = loader::list(&Source::File(f.clone())).unwrap()[0]
            .load(&mut None)
            .unwrap();
        assert!(
            e.traj.images.as_ref().is_some_and(|i| !i.is_empty()),
            "{}",
            f.display()
        );
        let masks = e
            .traj
            .plan
            .as_ref()
            .unwrap()
            .low_actions
            .iter()
            .filter(|a| a.discrete_action.args.mask.is_some())
            .count();
        assert!(masks > 0, "{}", f.display());
    }
}

#[test]
fn embedded_python_is_the_pyenv_one_with_numpy() {
    let r = etclip::sim::eval_python(
        "import sys, numpy\nresult = (sys.version_info[:2], numpy.__version__)",
    )
    .unwrap();
    assert!(r.starts_with("((3, 11), '2."), "{r}");
}

/// The stub etclip embeds is this checkout's sim_bridge (whatever else is installed), with the native
/// renderer `pip install -e ./sim_bridge` builds in place.
#[test]
fn embedded_sim_bridge_is_the_checkouts_with_its_native_renderer_when_built() {
    drop(PySim::start(&SimConfig::new(Backend::Stub)).unwrap()); // puts the checkout first on sys.path
    let r = etclip::sim::eval_python("import sim_bridge, sim_bridge.render as r\nresult = (sim_bridge.__file__, r.BACKEND)").unwrap();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("sim_bridge");
    assert!(r.contains(&dir.join("__init__.py").display().to_string()), "{r}");
    let built = std::fs::read_dir(&dir).unwrap().flatten().any(|e| {
        let name = e.file_name().to_string_lossy().into_owned();
        name.starts_with("_native") && name.ends_with(".so")
    });
    if built && std::env::var_os("SIM_BRIDGE_RENDERER").is_none() {
        assert!(r.ends_with("'native')"), "{r}");
    }
}

#[test]
fn stub_replays_one_expert_file_per_task_type() {
    let Some(root) = alfred() else { return };
    let sim = match PySim::start(&SimConfig::new(Backend::Stub)) {
        Ok(s) => s,
        Err(e) => panic!("stub simulator did not start: {e}"),
    };
    let mut runner = InProcess::new(
        AlfredEnv::new(sim, EnvSettings::default()),
        Box::new(ExpertPolicy::new()),
    );
    for f in full_samples(&root) {
        let r = &loader::list(&Source::File(f.clone())).unwrap()[0];
        let res = runner.run_one(r, &mut ());
        assert_eq!(res.status, Status::Ok, "{}: {:?}", f.display(), res.error);
        assert!(
            res.score.success,
            "{}: {}/{} conditions, first failure {:?}",
            f.display(),
            res.score.completed,
            res.score.total,
            res.first_failure
        );
        assert_eq!(res.score.path_len, res.score.path_len_weight);
    }
}

/// The expert's actions with each target named as E.T. names it (its class) and as a perfect detector
/// masks it, on the embedded episodes: what the evaluator lets a class-naming policy reach.
#[test]
fn class_and_mask_ceilings_on_the_embedded_episodes() {
    let refs = loader::list(&Source::Dir { dir: repo().join("episodes"), split: None }).unwrap();
    let mut sr = Vec::new();
    for targets in [ExpertTargets::Id, ExpertTargets::Class, ExpertTargets::Mask] {
        let sim = PySim::start(&SimConfig::new(Backend::Stub)).expect("stub simulator starts");
        let mut runner = InProcess::new(AlfredEnv::new(sim, EnvSettings::default()), Box::new(ExpertPolicy::with_targets(targets)));
        let results: Vec<EpisodeResult> = refs.iter().map(|r| runner.run_one(r, &mut ())).collect();
        assert!(results.iter().all(|r| r.status == Status::Ok && r.policy == ExpertPolicy::name_for(targets)));
        sr.push(results.iter().filter(|r| r.score.success).count() as f64 / results.len() as f64);
    }
    assert_eq!(sr[0], 1.0, "objectIds: every episode");
    assert!(sr[1] >= 0.95, "class ceiling {:.3}", sr[1]);
    assert!(sr[2] >= 0.98, "mask ceiling {:.3}", sr[2]);
}

#[test]
fn episode_without_task_type_runs_unscored() {
    let d = temp_dir("unscored");
    std::fs::create_dir_all(d.join("trial_T1")).unwrap();
    let text = GOOD
        .replace(r#""task_type":"pick_and_place_simple","#, "")
        .replace(
            r#""pddl_params":{"object_target":"Apple","parent_target":"Sink","mrecep_target":"","toggle_target":"","object_sliced":false},"#,
            "",
        );
    let text = text[..text.find(r#""plan""#).unwrap()].to_string()
        + &text[text.find(r#""turk_annotations""#).unwrap()..];
    std::fs::write(d.join("trial_T1/traj_data.json"), text).unwrap();
    let refs = loader::list(&Source::Dir {
        dir: d.clone(),
        split: None,
    })
    .unwrap();
    // No plan: the expert cannot act, so use a policy that stops at once.
    struct Stop;
    impl etclip::agent::Policy for Stop {
        fn name(&self) -> String {
            "stop".into()
        }
        fn reset(
            &mut self,
            _: &etclip::episode::Episode,
        ) -> Result<(), etclip::agent::PolicyError> {
            Ok(())
        }
        fn act(
            &mut self,
            _: &etclip::agent::Observation<'_>,
        ) -> Result<etclip::agent::Decision, etclip::agent::PolicyError> {
            Ok(etclip::agent::Decision::new(
                etclip::vocab::Action::Stop,
                None,
            ))
        }
    }
    let mut runner = InProcess::new(
        AlfredEnv::new(fake(), EnvSettings::default()),
        Box::new(Stop),
    );
    let r = runner.run_one(&refs[0], &mut ());
    assert_eq!(r.status, Status::Unscored);
    assert_eq!(
        (r.decisions, r.score.path_len, r.task_type.as_deref()),
        (1, 0, None)
    );
    let mut tally = etclip::eval::Tally::default();
    tally.add(&r);
    assert_eq!((tally.unscored, tally.breakdown.all.episodes), (1, 0));
    std::fs::remove_dir_all(&d).unwrap();
}

/// The binary end to end on embedded episodes plus a malformed one, in worker subprocesses.
#[test]
fn cli_eval_with_workers_records_every_episode() {
    let d = temp_dir("cli");
    let mut files: Vec<PathBuf> = Vec::new();
    fn walk(p: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(p).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.ends_with("traj_data.json") {
                out.push(p);
            }
        }
    }
    walk(&repo().join("episodes"), &mut files);
    files.sort();
    assert!(
        files.len() >= 2,
        "the embedded episodes/ folder has episodes"
    );
    for (i, f) in files.iter().take(2).enumerate() {
        std::fs::create_dir_all(d.join(format!("ep{i}"))).unwrap();
        std::fs::copy(f, d.join(format!("ep{i}/traj_data.json"))).unwrap();
    }
    std::fs::create_dir_all(d.join("zz_bad")).unwrap();
    std::fs::write(d.join("zz_bad/traj_data.json"), r#"{"task_id": 3}"#).unwrap();
    let out = d.join("out");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_etclip"))
        .args(["eval", "-q", "--workers", "2", "--episodes"])
        .arg(&d)
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let anns = 2 * 3;
    assert_eq!(s["episodes"], anns + 1);
    assert_eq!(s["errors"], 1);
    assert!(s["error_list"][0]["reason"]
        .as_str()
        .unwrap()
        .contains("zz_bad/traj_data.json"));
    assert_eq!(
        s["overall"]["successes"], anns,
        "the expert solves the embedded episodes"
    );
    assert_eq!(read_results(&out).unwrap().len(), anns + 1);
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn bench_eval_times_every_phase_of_a_decision_and_needs_no_files() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_etclip"))
        .args(["bench", "eval", "--limit", "2"])
        .env_remove("RAYON_NUM_THREADS")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("untrained"), "the bench says its E.T. is untrained: {text}");
    assert!(text.contains(", 1 compute threads;"), "a closed loop decides on one thread by default: {text}");
    for phase in ["simulator", "bridge", "backbone", "policy"] {
        let ms: f64 = text
            .lines()
            .find(|l| l.starts_with(phase))
            .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
            .unwrap_or_else(|| panic!("no {phase} figure in {text}"));
        assert!(ms > 0.0, "{phase} took no time: {text}");
    }
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_etclip"))
        .args(["bench", "eval", "--limit", "1"])
        .env("RAYON_NUM_THREADS", "2")
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stdout).contains(", 2 compute threads;"), "the user's RAYON_NUM_THREADS wins");
}

#[test]
fn summary_json_times_the_decisions_run_in_process() {
    let d = temp_dir("timing");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_etclip"))
        .args(["eval", "-q", "--policy", "random", "--limit", "2", "--out"])
        .arg(&d)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["timing"]["decisions"], s["decisions"]);
    let phases: Vec<&str> = s["timing"]["phases"].as_array().unwrap().iter().map(|p| p["phase"].as_str().unwrap()).collect();
    assert_eq!(phases, ["simulator", "bridge", "backbone", "policy", "other"]);
    std::fs::remove_dir_all(&d).unwrap();
}
