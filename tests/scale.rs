//! Evaluation at scale, through the binary on the embedded episodes: shards
//! merged equal the unsharded run line for line, merge refuses what does not
//! add up, a run killed with SIGKILL at a random point resumes to every
//! episode exactly once, and an injected simulator crash and hang each end as
//! one recorded error of a finished run; an E.T. served to the workers in batched steps gives the
//! results of one copy per worker.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use etclip::report::{read_planned, read_results, RESULTS};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("etclip-scale-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn etclip() -> Command {
    Command::new(env!("CARGO_BIN_EXE_etclip"))
}

/// `etclip eval -q` on the embedded valid_unseen episodes (42) into `out`, with `extra` arguments.
fn eval(out: &Path, extra: &[&str]) -> Output {
    let o = etclip()
        .args(["eval", "-q", "--split", "valid_unseen", "--episodes"])
        .arg(repo().join("episodes"))
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "eval {extra:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn merge(dirs: &[&Path], out: &Path) -> Output {
    etclip().arg("merge").args(dirs).arg("--out").arg(out).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// results.jsonl's lines without their timings.
fn lines_without_timing(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join(RESULTS))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().remove("wall_s");
            v
        })
        .collect()
}

#[test]
fn merged_shards_equal_the_unsharded_run_and_merge_refuses_what_does_not_add_up() {
    let d = temp_dir("merge");
    let full = d.join("full");
    eval(&full, &[]);
    let shards: Vec<PathBuf> = (0..3).map(|k| d.join(format!("shard{k}"))).collect();
    for (k, dir) in shards.iter().enumerate() {
        let shard = format!("{k}/3");
        // Workers finish out of order; merge restores the run order.
        let workers = if k == 1 { "2" } else { "0" };
        eval(dir, &["--shard", &shard, "--workers", workers]);
    }
    let merged = d.join("merged");
    let dirs: Vec<&Path> = shards.iter().map(PathBuf::as_path).collect();
    let o = merge(&dirs, &merged);
    assert!(o.status.success(), "{}", stderr(&o));
    let want = lines_without_timing(&full);
    assert_eq!(want.len(), 42);
    assert_eq!(lines_without_timing(&merged), want);
    assert_eq!(
        read_planned(&merged).unwrap(),
        read_planned(&full).unwrap()
    );
    let summary = |dir: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
    };
    let (m, f) = (summary(&merged), summary(&full));
    for key in ["episodes", "errors", "overall", "per_task_type"] {
        assert_eq!(m[key], f[key], "{key}");
    }
    assert_eq!(m["settings"]["merged_from"].as_array().unwrap().len(), 3);

    // Refusals, each naming what is wrong.
    let refused = |dirs: &[&Path], want: &str| {
        let out = d.join("refused");
        let o = merge(dirs, &out);
        assert!(!o.status.success(), "merge {dirs:?} was accepted");
        assert!(stderr(&o).contains(want), "{want:?} not in {}", stderr(&o));
        assert!(!out.join(RESULTS).exists());
    };
    refused(&dirs[..2], "missing shard 2/3");
    refused(&[dirs[0], dirs[0]], "shard0 is given twice");
    let copy = d.join("copy0");
    std::fs::create_dir_all(&copy).unwrap();
    for f in [RESULTS, "episodes.txt", "summary.json"] {
        std::fs::copy(shards[0].join(f), copy.join(f)).unwrap();
    }
    refused(&[dirs[0], &copy, dirs[1], dirs[2]], "shard 0/3 is given twice");
    refused(&[&full, dirs[0]], "sharded and unsharded runs can't be merged");
    let limited = d.join("limited");
    eval(&limited, &["--limit", "2"]);
    refused(&[&full, &limited], "is in both");
    let other = d.join("other");
    eval(&other, &["--shard", "2/3", "--max-fails", "5"]);
    refused(&[dirs[0], dirs[1], &other], "`env`");
    let text = std::fs::read_to_string(shards[2].join(RESULTS)).unwrap();
    let cut: Vec<&str> = text.lines().collect();
    std::fs::write(shards[2].join(RESULTS), cut[..cut.len() - 1].join("\n") + "\n").unwrap();
    refused(&dirs, "1 of its 14 episodes have no result");
    let o = merge(&[dirs[0]], &full);
    assert!(stderr(&o).contains("exists: merge into a new folder"), "{}", stderr(&o));
    std::fs::remove_dir_all(&d).unwrap();
}

/// `pid` and its descendants, from /proc's children lists.
fn process_tree(pid: u32) -> Vec<u32> {
    let mut all = vec![pid];
    let mut i = 0;
    while i < all.len() {
        let tasks = std::fs::read_dir(format!("/proc/{}/task", all[i]));
        for task in tasks.into_iter().flatten().flatten() {
            let kids = std::fs::read_to_string(task.path().join("children")).unwrap_or_default();
            all.extend(kids.split_whitespace().filter_map(|k| k.parse::<u32>().ok()));
        }
        i += 1;
    }
    all
}

/// Every line of results.jsonl is whole, and every planned episode has exactly one.
fn assert_each_episode_once(out: &Path) {
    let text = std::fs::read_to_string(out.join(RESULTS)).unwrap();
    assert!(text.ends_with('\n'), "torn last line");
    let mut count: HashMap<String, usize> = HashMap::new();
    for r in read_results(out).unwrap() {
        *count.entry(r.id).or_default() += 1;
    }
    let planned = read_planned(out).unwrap().unwrap();
    assert_eq!(count.len(), planned.len());
    for id in &planned {
        assert_eq!(count.get(id), Some(&1), "{id}");
    }
}

#[test]
fn killed_run_resumes_to_every_episode_exactly_once() {
    let d = temp_dir("kill");
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos();
    for round in 0..2u32 {
        let out = d.join(format!("run{round}"));
        // A random point of the run (about 6 s in all here), printed to reproduce a failure.
        let after_ms = 300 + (nanos / (round + 1)) % 4000;
        eprintln!("round {round}: SIGKILL after {after_ms} ms");
        let mut child = etclip()
            .args(["eval", "-q", "--workers", "2", "--split", "valid_unseen", "--episodes"])
            .arg(repo().join("episodes"))
            .arg("--out")
            .arg(&out)
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(after_ms as u64));
        // The whole evaluation: the parent and its workers, each by its id.
        let pids: Vec<String> = process_tree(child.id()).iter().map(u32::to_string).collect();
        // (One that ended in between makes kill complain.)
        let _ = Command::new("kill").arg("-KILL").args(&pids).status();
        eprintln!("round {round}: {}", child.wait().unwrap());
        if round == 1 {
            // What a kill in the middle of a write leaves.
            use std::io::Write;
            let mut f = std::fs::OpenOptions::new()
                .append(true)
                .create(true)
                .open(out.join(RESULTS))
                .unwrap();
            f.write_all(br#"{"id":"valid_unseen/pick_and"#).unwrap();
        }
        let before = read_results(&out).map(|r| r.len()).unwrap_or(0);
        eprintln!("round {round}: {before} results before resuming");
        eval(&out, &["--workers", "2", "--resume"]);
        assert_each_episode_once(&out);
    }
    // Resumed with nothing left: the figures are all the episodes', the rates this run's (none).
    let out = d.join("run1");
    eval(&out, &["--workers", "2", "--resume"]);
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let n = read_results(&out).unwrap().len();
    assert_eq!((s["episodes"].as_u64(), s["resumed"].as_u64(), s["episodes_per_min"].as_f64()), (Some(n as u64), Some(n as u64), Some(0.0)));
    let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(md.contains(&format!("for the 0 run now ({n} resumed)")), "{md}");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn injected_crash_and_hang_each_end_as_one_recorded_error() {
    let d = temp_dir("faults");
    let out = d.join("out");
    let listing = d.join("list");
    eval(&listing, &["--limit", "6"]);
    let ids = read_planned(&listing).unwrap().unwrap();
    let (crash, hang) = (&ids[1], &ids[4]);
    let o = etclip()
        .args(["eval", "-q", "--limit", "6", "--workers", "2", "--episode-timeout", "20"])
        .args(["--split", "valid_unseen", "--episodes"])
        .arg(repo().join("episodes"))
        .arg("--out")
        .arg(&out)
        .env("ETCLIP_INJECT_FAULT", format!("crash:{crash},hang:{hang}"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["episodes"], 6);
    assert_eq!(s["errors"], 2);
    let reasons: HashMap<&str, &str> = s["error_list"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| (e["id"].as_str().unwrap(), e["reason"].as_str().unwrap()))
        .collect();
    assert!(reasons[crash.as_str()].contains("simulator crashed"), "{reasons:?}");
    assert!(reasons[hang.as_str()].contains("timed out after 20 s"), "{reasons:?}");
    assert_eq!(s["overall"]["successes"], 4, "the other episodes ran on");
    assert_each_episode_once(&out);
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn expert_completes_every_subgoal_type_of_the_embedded_episodes() {
    let d = temp_dir("subgoals");
    let out = d.join("out");
    let o = etclip()
        .args(["eval", "-q", "--subgoals", "all", "--workers", "2", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["episodes"], 84);
    assert_eq!(s["errors"], 0);
    let per = s["per_subgoal"].as_object().unwrap();
    let types: Vec<&str> = per.keys().map(String::as_str).collect();
    assert_eq!(
        types,
        [
            "CleanObject", "CoolObject", "GotoLocation", "HeatObject", "PickupObject", "PutObject",
            "SliceObject", "ToggleObject"
        ]
    );
    for (name, m) in per {
        assert!(m["trials"].as_u64().unwrap() > 0, "{name}");
        assert_eq!(m["sr"], 1.0, "{name}: {m}");
        assert_eq!(m["plw_sr"], 1.0, "{name}: the expert takes no more than its own steps");
    }
    let bad = etclip()
        .args(["eval", "-q", "--subgoals", "PickupObject,Fly", "--out"])
        .arg(d.join("bad"))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(stderr(&bad).contains("unknown subgoal \"Fly\""), "{}", stderr(&bad));
    std::fs::remove_dir_all(&d).unwrap();
}

fn alfred() -> Option<PathBuf> {
    let r = etclip::loader::default_alfred_root(&repo());
    if r.is_none() {
        eprintln!("skipped: no ALFRED data (set ALFRED_ROOT or provide ../shared/alfred)");
    }
    r
}

#[test]
fn leaderboard_export_has_every_test_episode_in_alfreds_shape() {
    let Some(root) = alfred() else { return };
    let d = temp_dir("leaderboard");
    let export = |seen: &Path, unseen: &Path| {
        etclip()
            .arg("export-leaderboard")
            .arg("--seen")
            .arg(seen)
            .arg("--unseen")
            .arg(unseen)
            .arg("--out")
            .arg(d.join("submission.json"))
            .output()
            .unwrap()
    };
    // Real runs of a few episodes: their recorded THOR calls.
    let mut full = Vec::new();
    for (split, count) in [("tests_seen", 1533), ("tests_unseen", 1529)] {
        let run = d.join(format!("{split}-run"));
        let o = etclip()
            .args(["eval", "-q", "--policy", "random", "--limit", "2", "--split", split])
            .arg("--alfred-root")
            .arg(&root)
            .arg("--out")
            .arg(&run)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        let real: Vec<serde_json::Value> = std::fs::read_to_string(run.join(RESULTS))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert!(real.iter().all(|r| r["api_actions"].as_array().is_some_and(|a| !a.is_empty())));
        // Every episode of the split, each with a real line's actions.
        let refs = etclip::loader::list(&etclip::loader::Source::AlfredRoot {
            root: root.clone(),
            split: split.into(),
        })
        .unwrap();
        assert_eq!(refs.len(), count);
        let all = d.join(split);
        std::fs::create_dir_all(&all).unwrap();
        let mut text = String::new();
        for (i, r) in refs.iter().enumerate() {
            let mut line = real[i % real.len()].clone();
            line["id"] = r.id.clone().into();
            line["path"] = r.path.display().to_string().into();
            let task = r.path.parent().unwrap().file_name().unwrap().to_str().unwrap();
            line["task_id"] = task.into();
            text += &(line.to_string() + "\n");
        }
        std::fs::write(all.join(RESULTS), text).unwrap();
        full.push((run, all));
    }
    let o = export(&full[0].0, &full[1].0);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("2 episodes of tests_seen, the leaderboard wants all 1533"), "{}", stderr(&o));
    let o = export(&full[1].1, &full[0].1);
    assert!(stderr(&o).contains("is not in tests_seen"), "{}", stderr(&o));

    let o = export(&full[0].1, &full[1].1);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(d.join("submission.json")).unwrap();
    assert!(text.starts_with("{\n    \"tests_seen\": [\n        {\n"), "indent 4, keys sorted");
    let sub: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(sub.as_object().unwrap().len(), 2);
    for (split, count) in [("tests_seen", 1533), ("tests_unseen", 1529)] {
        let entries = sub[split].as_array().unwrap();
        assert_eq!(entries.len(), count, "{split}");
        for e in entries {
            let (task_id, actions) = e.as_object().unwrap().iter().next().unwrap();
            assert!(task_id.starts_with("trial_T"), "{task_id}");
            assert_eq!(e.as_object().unwrap().len(), 1);
            for a in actions.as_array().unwrap() {
                let name = a["action"].as_str().unwrap();
                if name == "PutObject" {
                    assert!(a["receptacleObjectId"].is_string());
                } else if name.ends_with("Object") {
                    assert!(a["objectId"].is_string(), "{a}");
                }
            }
        }
    }
    // The leaderboard's limits are fixed.
    let seen = &full[0].1;
    let text = std::fs::read_to_string(seen.join(RESULTS)).unwrap();
    std::fs::write(seen.join(RESULTS), text.replacen("\"max_steps\":1000", "\"max_steps\":400", 1)).unwrap();
    let o = export(&full[0].1, &full[1].1);
    assert!(stderr(&o).contains("ran with max_steps 400 and max_fails 10"), "{}", stderr(&o));
    std::fs::remove_dir_all(&d).unwrap();
}

/// A seeded, untrained E.T. checkpoint (cpu preset) with its backbone: speed and equality, not skill.
fn random_checkpoint(dir: &Path) {
    use etclip::nn::{init_seeded, var_builder};
    use etclip::policy::et::{Config, EpisodicTransformer};
    use etclip::policy::checkpoint::{self, Manifest};
    use etclip::tokenize::WordVocab;
    use etclip::vision::{Backbone, BackboneConfig};
    let words = WordVocab::build([]);
    let model = Config::cpu(words.len());
    let (vm, bb_vm) = (candle_nn::VarMap::new(), candle_nn::VarMap::new());
    EpisodicTransformer::new(&model, var_builder(&vm)).unwrap();
    init_seeded(&vm, 3, Config::init_rule).unwrap();
    let backbone = BackboneConfig::default();
    Backbone::new(&backbone, var_builder(&bb_vm)).unwrap();
    init_seeded(&bb_vm, 4, etclip::vision::init_rule).unwrap();
    checkpoint::save(dir, &Manifest::new(model, backbone, 3), &words, &vm, &bb_vm, None).unwrap();
}

#[test]
fn batched_policy_gives_the_results_of_one_policy_per_worker() {
    let d = temp_dir("batched");
    let ck = d.join("ck");
    random_checkpoint(&ck);
    let ck = ck.to_str().unwrap();
    let run = |name: &str, extra: &[&str]| {
        let out = d.join(name);
        let args = [&["--policy", ck, "--workers", "2", "--max-steps", "40"], extra].concat();
        eval(&out, &args);
        let mut lines = lines_without_timing(&out);
        lines.sort_by(|a, b| a["id"].as_str().cmp(&b["id"].as_str()));
        lines
    };
    let unbatched = run("unbatched", &[]);
    let batched = run("batched", &["--batch-policy"]);
    assert_eq!(unbatched.len(), 42);
    assert!(unbatched.iter().all(|l| l["status"] == "ok"), "{unbatched:?}");
    let decisions: u64 = unbatched.iter().map(|l| l["decisions"].as_u64().unwrap()).sum();
    assert!(decisions > 42 * 5, "{decisions} decisions: too few to compare");
    assert_eq!(batched, unbatched);
    std::fs::remove_dir_all(&d).unwrap();
}
