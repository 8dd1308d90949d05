//! `etclip recipe`: the smoke preset runs every stage on the embedded episodes, records them, and a
//! rerun skips them all.

use std::path::Path;
use std::process::Command;

fn recipe(out: &Path) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_etclip"))
        .args(["recipe", "--preset", "smoke", "--eval", "--seed", "3", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "etclip recipe:\n{text}");
    text
}

#[test]
fn smoke_recipe_runs_every_stage_once() {
    let out = std::env::temp_dir().join(format!("etclip-recipe-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    recipe(&out);
    let record: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("recipe.json")).unwrap()).unwrap();
    let names: Vec<&str> = record["done"].as_array().unwrap().iter().map(|d| d["stage"]["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["vision", "features", "corrective", "procedural", "procedural-features", "train", "eval-valid_unseen", "eval-embedded"]);
    assert_eq!(record["seed"], 3);
    let pretrain: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("vision/pretrain.json")).unwrap()).unwrap();
    assert!(pretrain["held_out"]["object_cells"].as_u64().unwrap() > 0, "{pretrain}");
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("eval/valid_unseen/summary.json")).unwrap()).unwrap();
    assert_eq!(summary["episodes"], 2, "{summary}");

    let again = recipe(&out);
    assert_eq!(again.matches("skipped").count(), 8, "{again}");
    let _ = std::fs::remove_dir_all(&out);
}

/// The vision bound's recipe is cpu-3h with only its vision stage swapped for the weightless oracle, and
/// cpu-3h's record (recipe.json) is as it was, so runs made before the oracle still resume.
#[test]
fn the_oracle_recipe_is_cpu_3h_on_perfect_vision() {
    use etclip::recipe::{stages, Preset};
    let (cnn, oracle) = (Preset::named("cpu-3h").unwrap(), Preset::named("cpu-3h-oracle").unwrap());
    let out = Path::new("runs/bound");
    let (a, b) = (stages(&cnn, out, 1, None, true), stages(&oracle, out, 1, None, true));
    assert_eq!(a[1..], b[1..]);
    assert!(b[0].commands[0].iter().any(|w| w == "--oracle") && !a[0].commands[0].iter().any(|w| w == "--oracle"));
    let record = serde_json::to_value(&cnn).unwrap();
    for field in ["vision_oracle", "procedural_per_type", "vision_from", "train_cache"] {
        assert!(record.get(field).is_none(), "{field}");
    }
}

/// cpu-1h takes its backbone from a checkpoint that ships with the code, and caches only part of ALFRED
/// train; its other stages are cpu-4h's.
#[test]
fn the_one_hour_recipe_starts_from_a_shipped_backbone() {
    use etclip::recipe::{stages, Preset};
    let p = Preset::named("cpu-1h").unwrap();
    let from = Path::new(env!("CARGO_MANIFEST_DIR")).join(p.vision_from.unwrap());
    etclip::policy::checkpoint::load(&from).unwrap_or_else(|e| panic!("cpu-1h's backbone: {e}"));
    let out = Path::new("runs/x");
    let (short, long) = (stages(&p, out, 1, None, true), stages(&Preset::named("cpu-4h").unwrap(), out, 1, None, true));
    let names = |s: &[etclip::recipe::Stage]| s.iter().map(|s| s.name.clone()).collect::<Vec<_>>();
    assert_eq!(names(&short), names(&long));
    assert!(short[0].commands[0].windows(2).any(|w| w[0] == "--backbone-from" && w[1] == p.vision_from.unwrap()));
    assert!(short[1].commands.iter().all(|c| c.windows(2).any(|w| w == ["--cache-limit", "2000"])));
    assert_eq!(short[2..short.len() - 4], long[2..long.len() - 4]);
}

/// cpu-4h's procedural demonstrations come from seen floor plans only: none of the embedded episodes'
/// unseen plans (10, 219, 308, 424) nor ALFRED's test-unseen ones.
#[test]
fn procedural_demonstrations_stay_off_the_unseen_floor_plans() {
    use etclip::recipe::{stages, Preset};
    let s = stages(&Preset::named("cpu-4h").unwrap(), Path::new("runs/x"), 1, None, true);
    let gen = &s.iter().find(|s| s.name == "procedural").unwrap().commands[0];
    let plans = &gen[gen.iter().position(|w| w == "--floor-plans").unwrap() + 1];
    let nums: Vec<u32> = plans.strip_prefix("procedural:").unwrap().split(',').map(|n| n.parse().unwrap()).collect();
    assert_eq!(nums.len(), 120 - 12);
    for unseen in [10, 219, 308, 424, 9, 29, 215, 226, 315, 325, 404, 425] {
        assert!(!nums.contains(&unseen), "{unseen}");
    }
    let train = &s.iter().find(|s| s.name == "train").unwrap().commands[0];
    assert!(train.windows(2).any(|w| w[0] == "--extra-episodes" && w[1] == "runs/x/procedural"));
    assert_eq!(s.last().unwrap().name, "eval-embedded");
    // recipe.json records these commands: nothing in them depends on where the checkout lies
    assert!(s.iter().flat_map(|s| &s.commands).flatten().all(|w| !w.starts_with('/')), "{s:?}");
}
