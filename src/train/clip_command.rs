//! `etclip pretrain-clip`: render and caption expert frames of training floor plans (ALFRED train, when
//! ALFRED data is there, and procedural stub scenes generated on the spot), pretrain a tiny CLIP on them,
//! and report its zero-shot object accuracy on held-out valid_unseen episodes next to chance.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use serde::Serialize;

use crate::clip::{captions, ClipConfig, ClipFolder, ClipTokenizer};
use crate::env::AlfredEnv;
use crate::episode::Episode;
use crate::gen::{self, FloorPlan, GenConfig};
use crate::loader::{self, Source};
use crate::sim::{Backend, PySim, SimConfig};
use crate::train::clip_pretrain::{self, PretrainOptions, ZeroShot};
use crate::train::command::{bar, DataArgs};
use crate::train::data::traj_key;
use crate::train::frames::replay_settings;

pub const REPORT_FILE: &str = "pretrain_report.json";

#[derive(Debug, Clone, Args)]
pub struct PretrainClipArgs {
    #[command(flatten)]
    pub data: DataArgs,
    /// Output folder: an HF-layout CLIP (config.json, model.safetensors, tokenizer.json) and pretrain_report.json.
    #[arg(long)]
    pub out: PathBuf,
    /// ALFRED train trajectories replayed (spread over the split; 0 = none). Skipped without ALFRED data.
    #[arg(long, default_value_t = 120)]
    pub trajectories: usize,
    /// Procedural floor plans to generate training episodes on (never a valid_unseen or tests_unseen number).
    #[arg(long, default_value = "procedural:6-8,11-14,206-210,306-307,309-311,406-408")]
    pub procedural: String,
    /// Procedural trajectories per task type (0 = no procedural scenes).
    #[arg(long, default_value_t = 3)]
    pub per_type: usize,
    /// Keep every N-th expert frame.
    #[arg(long, default_value_t = 3)]
    pub frame_stride: usize,
    /// Held-out split (its floor plans must be unseen) and how many of its trajectories to probe.
    #[arg(long, default_value = "valid_unseen")]
    pub heldout: String,
    #[arg(long, default_value_t = 80)]
    pub heldout_trajectories: usize,
    #[arg(long, default_value_t = 6)]
    pub epochs: usize,
    #[arg(long, default_value_t = 64)]
    pub batch_size: usize,
    #[arg(long, default_value_t = 5e-4)]
    pub lr: f64,
    #[arg(long, default_value_t = 0.1)]
    pub weight_decay: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, short)]
    pub quiet: bool,
}

#[derive(Debug, Serialize)]
struct Report {
    train_trajectories: usize,
    procedural_trajectories: usize,
    shots: usize,
    heldout: String,
    heldout_trajectories: usize,
    options: PretrainOptions,
    epoch_losses: Vec<f32>,
    /// Zero-shot before any training (the untrained model), then after each epoch.
    zero_shot: Vec<ZeroShot>,
    wall_s: f64,
}

/// One annotation per trajectory, at most `n` spread evenly.
fn trajectories(episodes: &[Episode], n: usize) -> Vec<&Episode> {
    let mut seen = std::collections::HashSet::new();
    let trajs: Vec<&Episode> = episodes.iter().filter(|e| seen.insert(traj_key(e))).collect();
    let n = n.min(trajs.len());
    (0..n).map(|i| trajs[i * trajs.len() / n]).collect()
}

fn floor_number(ep: &Episode) -> Option<u32> {
    ep.traj.scene.floor_plan.trim_start_matches(|c: char| !c.is_ascii_digit()).parse().ok()
}

pub fn pretrain_clip(a: &PretrainClipArgs) -> Result<()> {
    let start = std::time::Instant::now();
    std::fs::create_dir_all(&a.out).with_context(|| a.out.display().to_string())?;
    let sim = PySim::start(&SimConfig::new(Backend::Stub)).context("starting the stub simulator")?;
    let mut env = AlfredEnv::new(sim, replay_settings());
    let finishes = captions::Finishes::from_renderer().context("reading the renderer's styles")?;

    // Training episodes: ALFRED train (when there is ALFRED data) and freshly generated procedural scenes.
    let mut train: Vec<Episode> = Vec::new();
    if a.trajectories > 0 && a.data.episodes.is_none() {
        match a.data.episodes("train", None) {
            Ok(eps) => train.extend(trajectories(&eps, a.trajectories).into_iter().cloned()),
            Err(e) => eprintln!("pretrain-clip: no ALFRED train episodes ({e:#}); procedural scenes only"),
        }
    }
    let alfred_trajectories = train.len();
    let mut procedural = 0;
    if a.per_type > 0 {
        let floor_plans = FloorPlan::parse_list(&a.procedural)?;
        if let Some(fp) = floor_plans.iter().find(|f| gen::rules::split_of(f.num, "train") != "train") {
            bail!("--procedural: {} is a {} floor plan; CLIP pretrains on training floor plans only", fp.name, gen::rules::split_of(fp.num, "train"));
        }
        let dir = a.out.join("procedural_episodes");
        let cfg = GenConfig { floor_plans, per_type: a.per_type, seed: a.seed, out: dir.clone(), seen_split: "train".into(), tries_per_trajectory: 5, replay: false };
        let mut gen_env = AlfredEnv::new(PySim::start(&SimConfig::new(Backend::Stub))?, crate::env::EnvSettings::default());
        let report = gen::run(&mut gen_env, &cfg, &mut ())?;
        eprintln!("pretrain-clip: generated {} procedural trajectories in {}", report.written, dir.display());
        let refs = loader::list(&Source::Dir { dir, split: Some("train".into()) })?;
        let mut cache = None;
        for r in &refs {
            if r.repeat_idx == 0 {
                train.push(r.load(&mut cache)?);
                procedural += 1;
            }
        }
    }
    if train.is_empty() {
        bail!("no training episodes: give ALFRED data or --per-type > 0");
    }

    let heldout_eps = a.data.episodes(&a.heldout, None).with_context(|| format!("held-out split {}", a.heldout))?;
    let heldout = trajectories(&heldout_eps, a.heldout_trajectories);
    let train_plans: std::collections::HashSet<&str> = train.iter().map(|e| e.traj.scene.floor_plan.as_str()).collect();
    if let Some(ep) = heldout.iter().find(|e| train_plans.contains(e.traj.scene.floor_plan.as_str()) || floor_number(e).is_some_and(|n| gen::rules::split_of(n, "seen") == "seen")) {
        bail!("held-out episode {} is on {}, a floor plan that is seen in training", ep.id, ep.traj.scene.floor_plan);
    }

    let words = captions::caption_words();
    let tok = ClipTokenizer::word_level(words.iter().map(String::as_str), 32).map_err(anyhow::Error::msg)?;
    let cfg = ClipConfig::tiny(&tok);
    let size = cfg.vision_config.image_size;

    let refs: Vec<&Episode> = train.iter().collect();
    let pb = bar(refs.len(), a.quiet, "render {bar:30} {pos}/{len} {msg} [{elapsed_precise}<{eta_precise}]");
    let (shots, failed) = clip_pretrain::collect_shots(&mut env, &refs, size, a.frame_stride, &finishes, |i, n| {
        pb.set_position(i as u64);
        pb.set_message(format!("{n} shots"));
    });
    pb.finish_and_clear();
    for e in &failed {
        eprintln!("warning: skipping {e}");
    }
    let (probes, failed) = clip_pretrain::collect_probes(&mut env, &heldout, size);
    for e in &failed {
        eprintln!("warning: held-out: skipping {e}");
    }
    eprintln!(
        "pretrain-clip: {} shots from {} ALFRED train + {procedural} procedural trajectories; {} held-out interaction frames, {} target crops from {} {} trajectories",
        shots.len(), alfred_trajectories, probes.frames.len(), probes.crops.len(), heldout.len(), a.heldout
    );

    let opts = PretrainOptions { epochs: a.epochs, batch_size: a.batch_size, lr: a.lr, weight_decay: a.weight_decay, seed: a.seed };
    let mut zero_shot = Vec::new();
    let steps = shots.len().div_ceil(opts.batch_size);
    let pb = bar(steps * opts.epochs, a.quiet, "pretrain {bar:30} {pos}/{len} {msg} [{elapsed_precise}<{eta_precise}]");
    let mut eval_err = None;
    let (vars, model, losses) = clip_pretrain::pretrain(&cfg, &tok, &shots, &opts, |model, epoch, step, steps, loss| {
        if epoch == 0 && step == 0 {
            match clip_pretrain::zero_shot(model, &tok, &probes) {
                Ok(z) => zero_shot.push(z),
                Err(e) => eval_err = Some(e),
            }
        }
        pb.inc(1);
        pb.set_message(format!("epoch {} loss {loss:.3}", epoch + 1));
        if step + 1 == steps {
            match clip_pretrain::zero_shot(model, &tok, &probes) {
                Ok(z) => {
                    pb.println(format!("pretrain-clip: epoch {}: loss {loss:.3}; zero-shot {z}", epoch + 1));
                    zero_shot.push(z);
                }
                Err(e) => eval_err = Some(e),
            }
        }
    })?;
    pb.finish_and_clear();
    if let Some(e) = eval_err {
        return Err(e.into());
    }
    drop(model);
    ClipFolder::save(&a.out, &cfg, &vars, &tok)?;
    let report = Report {
        train_trajectories: alfred_trajectories,
        procedural_trajectories: procedural,
        shots: shots.len(),
        heldout: a.heldout.clone(),
        heldout_trajectories: heldout.len(),
        options: opts,
        epoch_losses: losses,
        zero_shot,
        wall_s: start.elapsed().as_secs_f64(),
    };
    std::fs::write(a.out.join(REPORT_FILE), serde_json::to_string_pretty(&report)? + "\n")?;
    if let (Some(first), Some(last)) = (report.zero_shot.first(), report.zero_shot.last()) {
        println!("zero-shot on {} ({} trajectories), over {} object words + none:", a.heldout, heldout.len(), captions::prompts().len() - 1);
        println!("  untrained: {first}");
        println!("  pretrained: {last}");
    }
    println!("wrote {} ({:.0} s)", a.out.display(), report.wall_s);
    Ok(())
}
