//! ET-CLIP end to end through the `etclip` binary on the embedded episodes: pretrain a tiny CLIP (one epoch,
//! a few generated procedural scenes), train E.T. a few steps with each variant (and `paper` with corrective
//! rollouts), and evaluate a `paper`
//! checkpoint closed-loop with and without its CLIP files: inference never runs CLIP, so the results match.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Whether `etclip ARGS` succeeded, and what it printed.
fn run(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_etclip")).args(args).env("RAYON_NUM_THREADS", "1").output().unwrap();
    (out.status.success(), format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
}

fn etclip(args: &[&str]) -> String {
    let (ok, text) = run(args);
    assert!(ok, "etclip {}:\n{text}", args.join(" "));
    text
}

/// results.jsonl without its timing fields, one line per episode.
fn results(dir: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(dir.join("results.jsonl")).unwrap();
    text.lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            if let Some(o) = v.as_object_mut() {
                o.retain(|k, _| !k.contains("time") && !k.ends_with("_s") && !k.contains("wall"));
            }
            v
        })
        .collect()
}

#[test]
fn each_variant_trains_and_eval_never_reads_clip() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let eps = repo.join("episodes");
    let eps = eps.to_str().unwrap();
    let tmp: PathBuf = std::env::temp_dir().join(format!("etclip-clip-smoke-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let path = |name: &str| tmp.join(name).to_str().unwrap().to_string();
    let (vision, clip) = (path("vision"), path("clip"));

    etclip(&[
        "pretrain-vision", "--episodes", eps, "--split", "episodes", "--out", &vision, "--trajectories", "2",
        "--epochs", "1", "--cache", "episodes", "--cache-limit", "6", "--max-refused", "1000", "--quiet",
    ]);
    let log = etclip(&[
        "pretrain-clip", "--episodes", eps, "--out", &clip, "--procedural", "procedural:6", "--per-type", "1",
        "--epochs", "1", "--heldout-trajectories", "2", "--quiet",
    ]);
    assert!(log.contains("zero-shot on valid_unseen") && log.contains("chance 0.012"), "{log}");

    for variant in ["paper", "control", "shared", "distill"] {
        let run = path(&format!("run-{variant}"));
        etclip(&[
            "train", "--episodes", eps, "--split", "episodes", "--valid", "", "--vision", &vision, "--out", &run,
            "--cached-only", "--epochs", "1", "--epoch-length", "4", "--batch-size", "2", "--clip", &clip,
            "--clip-variant", variant, "--quiet",
        ]);
        let ck = etclip::policy::checkpoint::load(Path::new(&run)).unwrap();
        assert_eq!(ck.manifest.epoch, 1, "{variant}");
        assert_eq!(ck.dir.join(etclip::train::clip_loss::AUX_FILE).exists(), variant != "control", "{variant}");
    }

    // A resumed run keeps its objective: `shared` does not go on as `control`, nor `control` as E.T.
    let run_shared = path("run-shared");
    let run_control = path("run-control");
    let resume = |dir: &str, objective: &[&str]| {
        let mut args = vec![
            "train", "--episodes", eps, "--split", "episodes", "--valid", "", "--vision", &vision, "--out", dir, "--cached-only",
            "--epochs", "2", "--epoch-length", "4", "--batch-size", "2", "--resume", "--quiet",
        ];
        args.extend(objective);
        run(&args)
    };
    for (dir, objective, found) in [(&run_shared, &["--clip-variant", "control"][..], "shared (alpha 0.5)"), (&run_control, &[][..], "control (alpha 0.5)")] {
        let (ok, text) = resume(dir, objective);
        assert!(!ok && text.contains("etclip.json") && text.contains(found), "{text}");
    }

    // with corrective rollouts, CLIP sees their expert's interaction frames
    etclip(&["corrective", "--episodes", eps, "--split", "episodes", "--vision", &vision, "--limit", "2", "--quiet"]);
    let corrective = Path::new(&vision).join("features").join("episodes-corrective");
    etclip(&[
        "train", "--episodes", eps, "--split", "episodes", "--valid", "", "--vision", &vision, "--out", &path("run-paper-dart"),
        "--cached-only", "--epochs", "1", "--epoch-length", "4", "--batch-size", "2", "--clip", &clip, "--clip-variant", "paper",
        "--corrective", corrective.to_str().unwrap(), "--quiet",
    ]);

    let run = path("run-paper");
    let eval = |out: &str| {
        etclip(&["eval", "--episodes", eps, "--policy", &run, "--limit", "2", "--max-steps", "15", "--out", out, "--quiet"]);
        results(Path::new(out))
    };
    let with_clip = eval(&path("eval-with"));
    assert_eq!(with_clip.len(), 2);
    for entry in std::fs::read_dir(&run).unwrap() {
        let dir = entry.unwrap().path();
        let _ = std::fs::remove_file(dir.join(etclip::train::clip_loss::AUX_FILE));
    }
    std::fs::remove_dir_all(&clip).unwrap();
    assert_eq!(eval(&path("eval-without")), with_clip, "results change without the CLIP files");
    let _ = std::fs::remove_dir_all(&tmp);
}
