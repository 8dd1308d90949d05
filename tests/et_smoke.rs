//! CI smoke path for E.T.: pretrain the backbone and cache features on stub renders, train a few steps,
//! evaluate the checkpoint closed-loop, all through the `etclip` binary on the embedded episodes
//! (episodes/), or on ALFRED's seven full samples when episodes/ is empty. Trajectories are cached even
//! if the stub refuses some expert actions: this checks the pipeline, not the stub's fidelity.

use std::path::{Path, PathBuf};
use std::process::Command;

fn episodes_dir() -> Option<PathBuf> {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let embedded = repo.join("episodes");
    let has_files = std::fs::read_dir(&embedded).map(|mut d| d.next().is_some()).unwrap_or(false);
    if has_files {
        return Some(embedded);
    }
    etclip::loader::default_alfred_root(repo).map(|r| r.join("full_samples")).filter(|p| p.exists())
}

fn etclip(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_etclip")).args(args).env("RAYON_NUM_THREADS", "1").output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "etclip {}:\n{text}", args.join(" "));
    text
}

/// `pretrain-vision` with `vision_args`, a few training steps and a two-episode closed-loop evaluation in a
/// fresh folder; returns the run folder's checkpoint manifest and the evaluation's summary.
fn pipeline(eps: &str, name: &str, vision_args: &[&str]) -> (etclip::policy::checkpoint::Manifest, serde_json::Value) {
    let tmp = std::env::temp_dir().join(format!("etclip-smoke-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let (vision, run, eval) = (tmp.join("vision"), tmp.join("run"), tmp.join("eval"));
    let (vision, run, eval) = (vision.to_str().unwrap(), run.to_str().unwrap(), eval.to_str().unwrap());

    let mut args = vec!["pretrain-vision", "--episodes", eps, "--split", "episodes", "--out", vision];
    args.extend(vision_args);
    args.extend(["--cache", "episodes", "--max-refused", "1000", "--quiet"]);
    let log = etclip(&args);
    assert!(log.contains("parity ok"), "{log}");

    etclip(&[
        "train", "--episodes", eps, "--split", "episodes", "--valid", "episodes", "--vision", vision, "--out", run,
        "--epochs", "1", "--epoch-length", "8", "--valid-limit", "4", "--failed-moves", "0.5", "--quiet",
    ]);
    let ck = etclip::policy::checkpoint::load(Path::new(run)).unwrap();
    assert_eq!(ck.manifest.epoch, 1);

    etclip(&["eval", "--episodes", eps, "--policy", run, "--limit", "2", "--max-steps", "20", "--out", eval, "--quiet"]);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(Path::new(eval).join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["episodes"], 2);
    assert_eq!(summary["errors"], 0, "{summary}");
    let _ = std::fs::remove_dir_all(&tmp);
    (ck.manifest, summary)
}

#[test]
fn pretrain_train_and_evaluate_on_embedded_episodes() {
    let Some(eps) = episodes_dir() else {
        eprintln!("skipped: episodes/ is empty and no ALFRED data (set ALFRED_ROOT)");
        return;
    };
    let (manifest, _) = pipeline(eps.to_str().unwrap(), "cnn", &["--trajectories", "4", "--epochs", "1"]);
    assert_eq!(manifest.backbone.sight, etclip::agent::Sight::Rgb);
}

/// The vision bound: an E.T. on the weightless oracle backbone caches, trains and evaluates as a CNN's does,
/// on oracle frames (one channel per object class and one of depth).
#[test]
fn the_oracle_backbone_trains_and_evaluates_on_oracle_frames() {
    let Some(eps) = episodes_dir() else {
        eprintln!("skipped: episodes/ is empty and no ALFRED data (set ALFRED_ROOT)");
        return;
    };
    let (manifest, _) = pipeline(eps.to_str().unwrap(), "oracle", &["--oracle"]);
    assert_eq!(manifest.backbone.sight, etclip::agent::Sight::Oracle);
    assert_eq!(manifest.model.vis_channels, etclip::vocab::vocab().object_classes.len() + 1);
}

/// `--backbone-from` takes a checkpoint's frozen backbone as it is, so a policy trained on its features
/// reads what that checkpoint reads; a folder that is no checkpoint is named in the error.
#[test]
fn pretrain_vision_takes_a_shipped_checkpoints_backbone() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let shipped = etclip::recipe::Preset::named("cpu-1h").unwrap().vision_from.unwrap();
    let tmp = std::env::temp_dir().join(format!("etclip-backbone-from-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let vision = tmp.join("vision");
    let from = repo.join(shipped);
    let log = etclip(&[
        "pretrain-vision", "--episodes", repo.join("episodes").to_str().unwrap(), "--split", "valid_unseen", "--out",
        vision.to_str().unwrap(), "--backbone-from", from.to_str().unwrap(), "--cache", "valid_unseen", "--cache-limit", "2", "-q",
    ]);
    assert!(log.contains("parity ok"), "{log}");
    let bytes = |p: &Path| std::fs::read(p.join("backbone.safetensors")).unwrap();
    assert_eq!(bytes(&vision), bytes(&from));
    let (cfg, _, _) = etclip::train::command::load_backbone(&vision).unwrap();
    assert_eq!(cfg, etclip::policy::checkpoint::load(&from).unwrap().manifest.backbone);

    let out = Command::new(env!("CARGO_BIN_EXE_etclip"))
        .args(["pretrain-vision", "--episodes", "episodes", "--out", vision.to_str().unwrap(), "--backbone-from", "no/such/checkpoint", "-q"])
        .current_dir(repo)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("no/such/checkpoint"), "{err}");
    let _ = std::fs::remove_dir_all(&tmp);
}
