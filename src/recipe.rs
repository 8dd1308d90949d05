//! `etclip recipe`: a named training recipe run end to end as one command — vision pretraining, feature
//! caching, corrective rollouts, training and (optionally) closed-loop evaluation — each stage an ordinary etclip command run
//! as a child process, so every stage is exactly what a user could type, and each resumes by itself.
//!
//! `<out>/recipe.json` records each finished stage (its commands and wall time); a rerun skips them
//! and resumes the first unfinished one (feature caches skip cached trajectories, `train --resume`
//! continues from the last epoch, `eval --resume` skips finished episodes).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Args)]
pub struct RecipeArgs {
    /// The recipe: cpu-4h (the 2-core CPU recipe: E.T.'s 20 passes over ALFRED train), cpu-1h (the shipped
    /// backbone, a third of ALFRED train and procedural demonstrations), cpu-3h (the earlier
    /// one: 6 samples per episode, corrective rollouts), cpu-3h-depth (the same with the backbone also learning
    /// depth), cpu-3h-oracle (the same on perfect vision: the vision bound), or smoke (seconds, on the
    /// embedded episodes).
    #[arg(long, default_value = "cpu-4h")]
    pub preset: String,
    /// Run folder: vision/, et/, eval/ and recipe.json.
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of every stage's weights, sampling and dropout (the same seed gives the same checkpoint).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// ALFRED root (default: $ALFRED_ROOT, else ../shared/alfred from the current folder).
    #[arg(long)]
    pub alfred_root: Option<PathBuf>,
    /// Also evaluate the last checkpoint closed loop on the preset's valid splits.
    #[arg(long)]
    pub eval: bool,
    /// Print the stages' commands and stop.
    #[arg(long)]
    pub dry_run: bool,
}

/// A recipe's settings. Every figure the README quotes for a preset comes from these values.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Preset {
    pub name: &'static str,
    /// Data: an ALFRED root, or the embedded episodes (`--episodes episodes`).
    pub alfred: bool,
    pub vision_trajectories: usize,
    pub vision_frame_stride: usize,
    pub vision_epochs: usize,
    pub vision_channels: [usize; 4],
    /// `pretrain-vision --depth-weight` (0: the class loss alone).
    pub vision_depth_weight: f32,
    /// `pretrain-vision --oracle`: no CNN, each cell's true class shares and depth (the vision bound; the
    /// other vision settings unused). Left out of recipe.json when false, so older records still match.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub vision_oracle: bool,
    /// Trajectories per valid split whose features are cached for teacher-forced validation.
    pub valid_cache: usize,
    /// Processes that cache the train split (and render corrective rollouts) side by side.
    pub shards: usize,
    /// Corrective (DART) rollouts per train trajectory (0: expert demonstrations only) and their
    /// per-step chance of a wrong navigation move (`etclip corrective`).
    pub corrective_per_trajectory: usize,
    pub corrective_noise: f32,
    /// Train trajectories rolled out (None = all): at ~70 rollouts/min a core, all 6.6k would take most of the budget.
    pub corrective_limit: Option<usize>,
    /// Generated demonstrations (`etclip gen --per-type N`) on the procedural floor plans outside ALFRED's
    /// unseen lists, trained on beside ALFRED's: what the embedded episodes are made of. Left out of
    /// recipe.json when 0, so older records still match.
    #[serde(skip_serializing_if = "is_zero")]
    pub procedural_per_type: usize,
    /// A checkpoint whose frozen backbone the vision stage takes instead of pretraining one (None:
    /// pretrain). Left out of recipe.json when None, as is `train_cache`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vision_from: Option<&'static str>,
    /// Train episodes whose trajectories are cached, spread over the split (None = all); training takes
    /// every annotation of a cached trajectory.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub train_cache: Option<usize>,
    pub train_split: &'static str,
    pub valid_splits: &'static [&'static str],
    pub epochs: usize,
    pub epoch_length: usize,
    pub lr: f64,
    /// Closed-loop evaluation: episodes per split (None = all) and ALFRED's step limit.
    pub eval_limit: Option<usize>,
    pub eval_max_steps: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl Preset {
    pub fn named(name: &str) -> Option<Preset> {
        let cpu_3h = Preset {
            name: "cpu-3h",
            alfred: true,
            vision_trajectories: 500,
            vision_frame_stride: 3,
            vision_epochs: 5,
            vision_channels: [16, 32, 64, 64],
            vision_depth_weight: 0.0,
            vision_oracle: false,
            valid_cache: 100,
            shards: 2,
            corrective_per_trajectory: 1,
            corrective_noise: 0.1,
            corrective_limit: Some(2000),
            procedural_per_type: 0,
            vision_from: None,
            train_cache: None,
            train_split: "train",
            valid_splits: &["valid_seen", "valid_unseen"],
            epochs: 8,
            epoch_length: 15000,
            lr: 5e-4,
            eval_limit: None,
            eval_max_steps: 1000,
        };
        // E.T.'s 20 passes over ALFRED train, on a lighter backbone and without corrective rollouts (neither a
        // better backbone nor DART moved closed-loop SR; samples did: a fit of 231 trajectories needs ~350
        // samples per episode): about 4 CPU-hours on 2 cores. Procedural demonstrations (about a tenth of
        // the episodes) teach the floor plans the embedded episodes use.
        let cpu_4h = Preset {
            name: "cpu-4h",
            vision_trajectories: 300,
            vision_epochs: 4,
            corrective_per_trajectory: 0,
            corrective_limit: None,
            procedural_per_type: 100,
            epochs: 20,
            epoch_length: 20_000,
            ..cpu_3h
        };
        // What fits a working session: instead of a vision stage, the backbone shipped in the checkpoint this
        // recipe makes (the cpu-3h recipe's, seed 1, byte for byte); 2,000 of ALFRED's 6,569 train
        // trajectories, the procedural demonstrations, 10 x 10,000 samples.
        let cpu_1h = Preset {
            name: "cpu-1h",
            vision_from: Some("checkpoints/et-cpu-1h-s1"),
            train_cache: Some(2_000),
            epochs: 10,
            epoch_length: 10_000,
            ..cpu_4h
        };
        match name {
            "cpu-4h" => Some(cpu_4h),
            "cpu-1h" => Some(cpu_1h),
            "cpu-3h" => Some(cpu_3h),
            // cpu-3h with a backbone that also learns each cell's depth: the candidate against the policy's
            // walks into walls (87 of 100 first failures on valid_seen are a blocked MoveAhead).
            "cpu-3h-depth" => Some(Preset { name: "cpu-3h-depth", vision_depth_weight: 1.0, ..cpu_3h }),
            // cpu-3h on perfect vision: what the policy reaches when the backbone is no longer the limit.
            "cpu-3h-oracle" => Some(Preset { name: "cpu-3h-oracle", vision_oracle: true, ..cpu_3h }),
            "smoke" => Some(Preset {
                name: "smoke",
                alfred: false,
                vision_trajectories: 6,
                vision_frame_stride: 4,
                vision_epochs: 1,
                vision_depth_weight: 1.0,
                valid_cache: 0,
                shards: 2,
                train_split: "valid_seen",
                valid_splits: &["valid_unseen"],
                epochs: 1,
                epoch_length: 16,
                corrective_limit: None,
                procedural_per_type: 1,
                eval_limit: Some(2),
                eval_max_steps: 30,
                ..cpu_3h
            }),
            _ => None,
        }
    }
}

/// One stage: commands (etclip arguments) run side by side; the stage is done when all exit 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stage {
    pub name: String,
    pub commands: Vec<Vec<String>>,
    /// Candle threads per command: 1 where commands run side by side (each takes a core) and for training
    /// and evaluation (as fast on one thread as on two, rust_stack.md §6); both cores for the backbone's
    /// convolutions, whose matmuls are large enough to split.
    pub threads: usize,
}

/// The stages of `preset` for one seed, writing under `out`.
pub fn stages(p: &Preset, out: &Path, seed: u64, alfred_root: Option<&Path>, eval: bool) -> Vec<Stage> {
    let path = |sub: &str| out.join(sub).display().to_string();
    let data: Vec<String> = match (p.alfred, alfred_root) {
        (true, Some(root)) => vec!["--alfred-root".into(), root.display().to_string()],
        (true, None) => vec![],
        (false, _) => vec!["--episodes".into(), crate::embedded::episodes_dir().display().to_string()],
    };
    let cmd = |words: &[&str], extra: &[String]| -> Vec<String> {
        [owned(words), data.clone(), extra.to_vec()].concat()
    };
    let vision = path("vision");
    let channels = p.vision_channels.map(|c| c.to_string()).join(",");
    let valid = p.valid_splits.join(",");
    let mut pretrain: Vec<String> = if p.vision_oracle {
        vec!["--out".into(), vision.clone(), "--oracle".into(), "--cache".into(), valid.clone(), "-q".into()]
    } else if let Some(from) = p.vision_from {
        vec!["--out".into(), vision.clone(), "--backbone-from".into(), from.into(), "--cache".into(), valid.clone(), "-q".into()]
    } else {
        vec![
            "--out".into(), vision.clone(), "--split".into(), p.train_split.into(),
            "--trajectories".into(), p.vision_trajectories.to_string(), "--frame-stride".into(), p.vision_frame_stride.to_string(),
            "--epochs".into(), p.vision_epochs.to_string(), "--channels".into(), channels, "--seed".into(), seed.to_string(),
            "--score-split".into(), p.valid_splits.last().copied().unwrap_or("valid_unseen").into(), "--cache".into(), valid.clone(), "-q".into(),
        ]
    };
    if p.valid_cache > 0 {
        pretrain.extend(["--cache-limit".into(), p.valid_cache.to_string()]);
    }
    if p.vision_depth_weight > 0.0 {
        pretrain.extend(["--depth-weight".into(), p.vision_depth_weight.to_string()]);
    }
    let train_limit: Vec<String> = p.train_cache.map(|n| vec!["--cache-limit".into(), n.to_string()]).unwrap_or_default();
    let mut out_stages = vec![
        Stage { name: "vision".into(), commands: vec![cmd(&["pretrain-vision"], &pretrain)], threads: 2 },
        Stage {
            name: "features".into(),
            commands: (0..p.shards)
                .map(|i| {
                    let shard = format!("{i}/{}", p.shards);
                    cmd(&["pretrain-vision", "--skip-pretrain", "--out", &vision, "--cache", p.train_split, "--shard", &shard, "-q"], &train_limit)
                })
                .collect(),
            threads: 1,
        },
    ];
    let mut train = vec![
        "--epochs".into(), p.epochs.to_string(), "--epoch-length".into(), p.epoch_length.to_string(),
        "--lr".into(), p.lr.to_string(), "--seed".into(), seed.to_string(),
    ];
    if p.corrective_per_trajectory > 0 {
        let per = p.corrective_per_trajectory.to_string();
        let noise = p.corrective_noise.to_string();
        out_stages.push(Stage {
            name: "corrective".into(),
            commands: (0..p.shards)
                .map(|i| {
                    let shard = format!("{i}/{}", p.shards);
                    let args = ["corrective", "--vision", &vision, "--split", p.train_split, "--per-trajectory", &per, "--noise", &noise, "--shard", &shard, "-q"];
                    let mut extra = vec!["--seed".to_string(), seed.to_string()];
                    if let Some(n) = p.corrective_limit {
                        extra.extend(["--limit".into(), n.to_string()]);
                    }
                    cmd(&args, &extra)
                })
                .collect(),
            threads: 1,
        });
        train.extend(["--corrective".into(), path(&format!("vision/features/{}-corrective", p.train_split))]);
    }
    if p.procedural_per_type > 0 {
        let demos = path("procedural");
        let plans = format!("procedural:{}", procedural_training_plans().iter().map(u32::to_string).collect::<Vec<_>>().join(","));
        let gen = ["gen", "--floor-plans", &plans, "--per-type", &p.procedural_per_type.to_string(), "--seed", &(1000 + seed).to_string(), "--seen-split", p.train_split, "--out", &demos];
        out_stages.push(Stage { name: "procedural".into(), commands: vec![owned(&gen)], threads: 1 });
        out_stages.push(Stage {
            name: "procedural-features".into(),
            commands: (0..p.shards)
                .map(|i| {
                    let shard = format!("{i}/{}", p.shards);
                    owned(&["pretrain-vision", "--skip-pretrain", "--out", &vision, "--episodes", &demos, "--cache", p.train_split, "--shard", &shard, "-q"])
                })
                .collect(),
            threads: 1,
        });
        train.extend(["--extra-episodes".into(), demos]);
    }
    out_stages.push(Stage {
        name: "train".into(),
        commands: vec![cmd(&["train", "--vision", &vision, "--out", &path("et"), "--split", p.train_split, "--valid", &valid, "--cached-only", "--resume", "-q"], &train)],
        threads: 1,
    });
    if eval {
        for split in p.valid_splits {
            let args = ["eval", "--split", split, "--policy", &path("et"), "--obstruction-fix", "--workers", "2", "--resume", "-q", "--out", &path(&format!("eval/{split}"))];
            let mut extra = vec!["--max-steps".to_string(), p.eval_max_steps.to_string()];
            if let Some(n) = p.eval_limit {
                extra.extend(["--limit".into(), n.to_string()]);
            }
            out_stages.push(Stage { name: format!("eval-{split}"), commands: vec![cmd(&args, &extra)], threads: 1 });
        }
        if p.procedural_per_type > 0 {
            // as the README's main command runs the shipped checkpoint: no data flag means the embedded episodes
            let args = ["eval", "--policy", &path("et"), "--workers", "2", "--resume", "-q", "--out", &path("eval/embedded")];
            let mut command = owned(&args);
            if let Some(n) = p.eval_limit {
                command.extend(["--limit".into(), n.to_string()]);
            }
            out_stages.push(Stage { name: "eval-embedded".into(), commands: vec![command], threads: 1 });
        }
    }
    out_stages
}

fn owned(words: &[&str]) -> Vec<String> {
    words.iter().map(|w| w.to_string()).collect()
}

/// The procedural floor plans a recipe may train on: every room's 30, less ALFRED's valid- and test-unseen
/// numbers (the embedded episodes' unseen plans among them).
fn procedural_training_plans() -> Vec<u32> {
    [1..=30, 201..=230, 301..=330, 401..=430]
        .into_iter()
        .flatten()
        .filter(|&n| crate::gen::rules::split_of(n, "train") == "train")
        .collect()
}

/// What `<out>/recipe.json` holds: the preset, the seed and each finished stage.
#[derive(Debug, Default, Serialize, Deserialize)]
struct Record {
    preset: serde_json::Value,
    seed: u64,
    done: Vec<Done>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct Done {
    stage: Stage,
    seconds: f64,
    /// The binary that ran the stage (None in records made before builds were recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    build: Option<crate::build_id::BuildId>,
}

pub fn run(a: &RecipeArgs) -> Result<()> {
    let preset = Preset::named(&a.preset).with_context(|| format!("unknown recipe preset {:?} (cpu-4h, cpu-1h, cpu-3h, cpu-3h-depth, cpu-3h-oracle, smoke)", a.preset))?;
    let stages = stages(&preset, &a.out, a.seed, a.alfred_root.as_deref(), a.eval);
    if a.dry_run {
        for s in &stages {
            for c in &s.commands {
                println!("[{}] etclip {}", s.name, c.join(" "));
            }
        }
        return Ok(());
    }
    std::fs::create_dir_all(&a.out).with_context(|| a.out.display().to_string())?;
    let record_path = a.out.join("recipe.json");
    let mut record: Record = match std::fs::read_to_string(&record_path) {
        Ok(text) => serde_json::from_str(&text).with_context(|| format!("{}: not a recipe record", record_path.display()))?,
        Err(_) => Record::default(),
    };
    let preset_json = serde_json::to_value(&preset)?;
    if !record.done.is_empty() && (record.preset != preset_json || record.seed != a.seed) {
        bail!("{}: made by another preset or seed (field `preset` / `seed`); use another --out", record_path.display());
    }
    (record.preset, record.seed) = (preset_json, a.seed);
    let exe = std::env::current_exe().context("locating the etclip binary")?;
    for stage in stages {
        if let Some(d) = record.done.iter().find(|d| d.stage == stage) {
            eprintln!("recipe: {} done ({:.0} s), skipped", stage.name, d.seconds);
            continue;
        }
        eprintln!("recipe: {} ...", stage.name);
        let start = Instant::now();
        let threads = stage.threads.to_string();
        let children = stage
            .commands
            .iter()
            .map(|c| Command::new(&exe).args(c).env("RAYON_NUM_THREADS", &threads).spawn().with_context(|| format!("starting etclip {}", c.join(" "))))
            .collect::<Result<Vec<_>>>()?;
        for (mut child, c) in children.into_iter().zip(&stage.commands) {
            let status = child.wait()?;
            if !status.success() {
                bail!("recipe stage {}: `etclip {}` failed ({status}); rerun the recipe to resume", stage.name, c.join(" "));
            }
        }
        let seconds = start.elapsed().as_secs_f64();
        eprintln!("recipe: {} done in {seconds:.0} s", stage.name);
        record.done.push(Done { stage, seconds, build: Some(crate::build_id::current().clone()) });
        let tmp = record_path.with_extension("json.part");
        std::fs::write(&tmp, serde_json::to_string_pretty(&record)?)?;
        std::fs::rename(&tmp, &record_path)?;
    }
    let total: f64 = record.done.iter().map(|d| d.seconds).sum();
    eprintln!("recipe: all stages done, {total:.0} s of wall time in all");
    Ok(())
}
