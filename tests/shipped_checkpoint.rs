//! The shipped checkpoints (checkpoints/<name>/, made by tools/ship_checkpoint.py): each loads by path
//! with no other file, its short evaluations give the per-episode outcomes its scores.json records, and
//! the README quotes its full-split scores. ALFRED checks skip plainly without ALFRED data.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

#[path = "support/cli.rs"]
mod cli;

const OUTCOME: [&str; 7] = ["id", "status", "success", "completed", "total", "decisions", "end"];

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn shipped() -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(repo().join("checkpoints"))
        .map(|d| d.flatten().map(|e| e.path()).filter(|p| p.join("scores.json").exists()).collect())
        .unwrap_or_default();
    dirs.sort();
    dirs
}

fn scores(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("scores.json")).unwrap()).unwrap()
}

#[test]
fn shipped_checkpoints_load_by_path_and_fit_in_20_mb() {
    for dir in shipped() {
        let ck = etclip::policy::checkpoint::load(&dir).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(ck.manifest.seed, scores(&dir)["seed"].as_u64().unwrap(), "{}", dir.display());
        let size: u64 = std::fs::read_dir(&dir).unwrap().flatten().map(|e| e.metadata().unwrap().len()).sum();
        assert!(size <= 20 << 20, "{}: {size} bytes", dir.display());
        assert!(!dir.join("optim.safetensors").exists(), "{}: optimiser state is not shipped", dir.display());
    }
}

#[test]
fn shipped_checkpoints_score_what_scores_json_and_the_readme_say() {
    let readme = std::fs::read_to_string(repo().join("README.md")).unwrap();
    let alfred = etclip::loader::default_alfred_root(repo());
    for dir in shipped() {
        let s = scores(&dir);
        let name = s["checkpoint"].as_str().unwrap();
        for (split, e) in s["evaluations"].as_object().unwrap() {
            let quoted = format!("{:.3} / {:.3}", e["sr"].as_f64().unwrap(), e["gc"].as_f64().unwrap());
            assert!(readme.contains(&quoted), "README.md does not quote {name}'s {split} SR / GC {quoted}");
        }
        for check in s["checks"].as_array().unwrap() {
            let label = format!("{name}: {}", check["name"].as_str().unwrap());
            let mut args: Vec<String> = check["args"].as_array().unwrap().iter().map(|a| a.as_str().unwrap().to_string()).collect();
            if let Some(i) = args.iter().position(|a| a == "--alfred") {
                let Some(root) = &alfred else {
                    eprintln!("skipped {label}: no ALFRED data (set ALFRED_ROOT or provide ../shared/alfred)");
                    continue;
                };
                args.splice(i..=i, ["--alfred-root".to_string(), root.display().to_string()]);
            }
            let out = std::env::temp_dir().join(format!("etclip-shipped-{}-{}", std::process::id(), label.replace([' ', ':'], "_")));
            let _ = std::fs::remove_dir_all(&out);
            let status = Command::new(env!("CARGO_BIN_EXE_etclip"))
                .current_dir(repo())
                .args(["eval", "--policy", &dir.display().to_string(), "--workers", "1", "-q", "--out", &out.display().to_string()])
                .args(&args)
                .env("RAYON_NUM_THREADS", "1")
                .status()
                .unwrap();
            assert!(status.success(), "{label}: etclip eval failed");
            let mut got: Vec<Value> = std::fs::read_to_string(out.join("results.jsonl"))
                .unwrap()
                .lines()
                .map(|l| serde_json::from_str::<Value>(l).unwrap())
                .map(|line| OUTCOME.iter().map(|&k| (k.to_string(), line[k].clone())).collect::<serde_json::Map<_, _>>().into())
                .collect();
            got.sort_by(|a: &Value, b: &Value| a["id"].as_str().cmp(&b["id"].as_str()));
            let want = check["episodes"].as_array().unwrap();
            assert_eq!(got.len(), want.len(), "{label}: episode count");
            for (g, w) in got.iter().zip(want) {
                assert_eq!(g, w, "{label}: episode {} differs from scores.json", w["id"]);
            }
            let _ = std::fs::remove_dir_all(&out);
        }
    }
}

/// A learned policy: on the embedded checks (which the test above reruns) the shipped checkpoint does some
/// episodes; the random policy does none of the 84.
#[test]
fn shipped_checkpoints_do_some_embedded_episodes() {
    for dir in shipped() {
        let s = scores(&dir);
        let embedded: Vec<&Value> = s["checks"].as_array().unwrap().iter().filter(|c| c["name"].as_str().unwrap().starts_with("embedded")).collect();
        let done = embedded.iter().flat_map(|c| c["episodes"].as_array().unwrap()).filter(|e| e["success"] == true).count();
        assert!(!embedded.is_empty() && done > 0, "{}: {done} embedded check episodes succeed", dir.display());
    }
}

#[test]
fn debug_steps_an_embedded_episode_with_each_shipped_checkpoint() {
    for dir in shipped() {
        let policy = dir.display().to_string();
        let out = cli::etclip(&["debug", "pick_heat_then_place_in_recep-Egg-None-CounterTop-5", "--policy", &policy], "step 3\nquit\n");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{policy}: {}", String::from_utf8_lossy(&out.stderr));
        assert!(text.contains("step 2: ") && text.contains("left at step 3"), "{policy}:\n{text}");
    }
}
