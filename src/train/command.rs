//! The command edge of training: `etclip pretrain-vision` and `etclip train`
//! arguments (clap) and the functions `main` calls. Everything below this module returns typed errors;
//! here they are gathered with anyhow and progress is printed.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use crate::agent::Sight;
use crate::env::AlfredEnv;
use crate::episode::Episode;
use crate::loader::{self, default_alfred_root, Source};
use crate::nn::var_builder;
use crate::policy::checkpoint;
use crate::policy::et::Config;
use crate::sim::{Backend, PySim, SimConfig};
use crate::tokenize::WordVocab;
use crate::train::clip_frames::{self, ClipFrames};
use crate::train::clip_loss::{self, EtClip, Variant};
use crate::train::data::{self, traj_key, FeatureStore, Sample};
use crate::train::failed_moves;
use crate::train::frames::{cache_features, replay, replay_settings};
use crate::train::trainer::{self, Dataset, Run, TrainOptions};
use crate::vision::{self, Backbone, BackboneConfig, LabelledImages, PretrainOptions};

/// In a vision folder: the backbone's config and weights, and `features/<split>/` caches.
pub const BACKBONE_CONFIG: &str = "backbone.json";
/// In a vision folder: what pretraining did and its held-out cell scores.
pub const PRETRAIN_REPORT: &str = "pretrain.json";

/// Where episodes come from (shared by the training commands).
#[derive(Debug, Clone, Args)]
pub struct DataArgs {
    /// ALFRED root (default: $ALFRED_ROOT, else ../shared/alfred from the current folder).
    #[arg(long)]
    pub alfred_root: Option<PathBuf>,
    /// A folder of traj_data.json files instead of an ALFRED root (all of them form the split "episodes",
    /// or the splits of its splits.json).
    #[arg(long, conflicts_with = "alfred_root")]
    pub episodes: Option<PathBuf>,
}

impl DataArgs {
    pub fn source(&self, split: &str) -> Result<Source> {
        if let Some(dir) = &self.episodes {
            let split = (split != "episodes").then(|| split.to_string());
            return Ok(Source::Dir { dir: dir.clone(), split });
        }
        let root = match &self.alfred_root {
            Some(r) => r.clone(),
            None => default_alfred_root(std::path::Path::new("."))
                .context("no ALFRED data: pass --alfred-root, set ALFRED_ROOT, or use --episodes")?,
        };
        Ok(Source::AlfredRoot { root, split: split.to_string() })
    }

    /// Load a split's episodes (at most `limit`, spread evenly over the split); unreadable ones are
    /// reported and skipped.
    pub fn episodes(&self, split: &str, limit: Option<usize>) -> Result<Vec<Episode>> {
        let source = self.source(split)?;
        let refs = loader::list(&source).with_context(|| format!("listing split {split}"))?;
        let refs: Vec<_> = match limit {
            Some(n) if n < refs.len() => (0..n).map(|i| refs[i * refs.len() / n].clone()).collect(),
            _ => refs,
        };
        let mut cache = None;
        let mut out = Vec::with_capacity(refs.len());
        for r in &refs {
            match r.load(&mut cache) {
                Ok(ep) => out.push(ep),
                Err(e) => eprintln!("warning: skipping {}: {e}", r.id),
            }
        }
        Ok(out)
    }
}

pub(crate) fn bar(len: usize, quiet: bool, template: &str) -> ProgressBar {
    let b = if quiet { ProgressBar::hidden() } else { ProgressBar::new(len as u64) };
    b.set_style(ProgressStyle::with_template(template).expect("valid template"));
    b
}

#[derive(Debug, Clone, Args)]
pub struct PretrainVisionArgs {
    #[command(flatten)]
    pub data: DataArgs,
    /// Output folder: backbone.json, backbone.safetensors, features/<split>/.
    #[arg(long)]
    pub out: PathBuf,
    /// Split whose expert frames train the backbone.
    #[arg(long, default_value = "train")]
    pub split: String,
    /// Trajectories replayed for pretraining (spread over the split).
    #[arg(long, default_value_t = 400)]
    pub trajectories: usize,
    /// Keep every N-th frame of a replayed trajectory for pretraining.
    #[arg(long, default_value_t = 3)]
    pub frame_stride: usize,
    #[arg(long, default_value_t = 5)]
    pub epochs: usize,
    #[arg(long, default_value_t = 32)]
    pub batch_size: usize,
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Weight of the per-cell depth loss (L1 in metres, from the stub's depth frame) beside the class
    /// loss: walls and floor have no class, so without it the features need not say how far the wall
    /// ahead is (0: class loss only).
    #[arg(long, default_value_t = 0.0)]
    pub depth_weight: f32,
    /// Output channels of the backbone's four convolutions (the last is the feature width).
    #[arg(long, value_delimiter = ',', default_value = "16,32,64,64")]
    pub channels: Vec<usize>,
    /// Split of the held-out frames the pretrained backbone's cell labels are scored on.
    #[arg(long, default_value = "valid_unseen")]
    pub score_split: String,
    /// Trajectories of --score-split rendered for that score (0: no score).
    #[arg(long, default_value_t = 50)]
    pub score_trajectories: usize,
    /// Reuse the backbone already in --out (only cache features).
    #[arg(long)]
    pub skip_pretrain: bool,
    /// No CNN: write the weightless oracle backbone, whose features are each cell's true class shares and
    /// depth read off oracle frames (`vision::oracle_frame`), then cache as usual. A policy trained on it
    /// bounds what better vision can give.
    #[arg(long, conflicts_with = "skip_pretrain")]
    pub oracle: bool,
    /// No pretraining: take the frozen backbone of this checkpoint (e.g. a shipped one), then cache as
    /// usual, so that a policy trained here reads the same features as that checkpoint's.
    #[arg(long, value_name = "CHECKPOINT", conflicts_with_all = ["skip_pretrain", "oracle"])]
    pub backbone_from: Option<PathBuf>,
    /// Splits whose expert-frame features are cached with the frozen backbone (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "train,valid_seen,valid_unseen")]
    pub cache: Vec<String>,
    /// Cache at most N episodes per split (spread over the split).
    #[arg(long)]
    pub cache_limit: Option<usize>,
    /// Cache a trajectory only if the simulator refused at most N of its expert actions.
    #[arg(long, default_value_t = 0)]
    pub max_refused: usize,
    /// Cache only shard I of N of each split (every N-th distinct trajectory starting at I), so that N
    /// processes fill one cache side by side, e.g. 0/2 and 1/2 on two cores.
    #[arg(long, value_parser = crate::args::parse_shard, requires = "skip_pretrain")]
    pub shard: Option<(usize, usize)>,
    #[arg(long, short)]
    pub quiet: bool,
}

pub(crate) fn start_env() -> Result<AlfredEnv<PySim>> {
    let sim = PySim::start(&SimConfig::new(Backend::Stub)).context("starting the stub simulator")?;
    Ok(AlfredEnv::new(sim, replay_settings()))
}

/// Load a frozen backbone from a vision folder.
pub fn load_backbone(dir: &Path) -> Result<(BackboneConfig, candle_nn::VarMap, Backbone)> {
    let cfg_path = dir.join(BACKBONE_CONFIG);
    let text = std::fs::read_to_string(&cfg_path).with_context(|| format!("{}: run `etclip pretrain-vision` first", cfg_path.display()))?;
    let cfg: BackboneConfig = serde_json::from_str(&text).with_context(|| cfg_path.display().to_string())?;
    let vm = candle_nn::VarMap::new();
    let backbone = Backbone::new(&cfg, var_builder(&vm))?;
    checkpoint::load_vars(&vm, &dir.join(checkpoint::BACKBONE_FILE))?;
    Ok((cfg, vm, backbone))
}

/// Expert frames of `n` trajectories spread over `episodes` (one annotation each: frames depend only on
/// the trajectory), every `stride`-th, with their cell labels and depths.
fn render_labelled(env: &mut AlfredEnv<PySim>, episodes: &[Episode], n: usize, stride: usize, cfg: &BackboneConfig, quiet: bool) -> LabelledImages {
    let mut seen = std::collections::HashSet::new();
    let trajs: Vec<&Episode> = episodes.iter().filter(|e| seen.insert(traj_key(e))).collect();
    let n = n.min(trajs.len());
    let mut images = LabelledImages::new(cfg);
    let pb = bar(n, quiet, "render {bar:30} {pos}/{len} {msg} [{elapsed_precise}<{eta_precise}]");
    let (mut refused, mut failed) = (0, 0);
    for ep in (0..n).map(|i| trajs[i * trajs.len() / n]) {
        pb.inc(1);
        let (frames, r) = match replay(env, ep, Sight::Rgb, Some((images.grid, stride.max(1)))) {
            Ok(x) => x,
            Err(e) => {
                pb.println(format!("warning: skipping {e}"));
                failed += 1;
                continue;
            }
        };
        refused += r;
        for f in frames.iter().step_by(stride.max(1)) {
            images.push(&f.frame, &f.cells, &f.depths);
        }
        pb.set_message(format!("{} frames", images.len()));
    }
    pb.finish();
    if refused > 0 || failed > 0 {
        eprintln!("warning: {failed} trajectories could not be replayed; the stub refused {refused} expert actions");
    }
    images
}

/// What pretraining did and how well the backbone names each cell's classes on held-out renders
/// (`pretrain.json` in the vision folder).
#[derive(Debug, serde::Serialize)]
struct PretrainReport<'a> {
    options: &'a PretrainOptions,
    backbone: &'a BackboneConfig,
    trajectories: usize,
    frames: usize,
    epoch_losses: Vec<f32>,
    held_out_split: &'a str,
    held_out: Option<vision::CellScores>,
    seconds: f64,
}

pub fn pretrain_vision(a: &PretrainVisionArgs) -> Result<()> {
    std::fs::create_dir_all(&a.out).with_context(|| a.out.display().to_string())?;
    let mut env = start_env()?;
    if a.oracle {
        candle_nn::VarMap::new().save(a.out.join(checkpoint::BACKBONE_FILE))?;
        std::fs::write(a.out.join(BACKBONE_CONFIG), serde_json::to_string_pretty(&BackboneConfig::oracle())?)?;
    } else if let Some(from) = &a.backbone_from {
        let ck = checkpoint::load(from)?;
        std::fs::copy(ck.dir.join(checkpoint::BACKBONE_FILE), a.out.join(checkpoint::BACKBONE_FILE))
            .with_context(|| format!("copying {}'s backbone", ck.dir.display()))?;
        std::fs::write(a.out.join(BACKBONE_CONFIG), serde_json::to_string_pretty(&ck.manifest.backbone)?)?;
    } else if !a.skip_pretrain {
        let start = std::time::Instant::now();
        let channels = a.channels.as_slice().try_into().map_err(|_| anyhow::anyhow!("--channels takes four widths, got {:?}", a.channels))?;
        let cfg = BackboneConfig { channels, ..BackboneConfig::default() };
        let images = render_labelled(&mut env, &a.data.episodes(&a.split, None)?, a.trajectories, a.frame_stride, &cfg, a.quiet);
        let opts = PretrainOptions { epochs: a.epochs, batch_size: a.batch_size, lr: a.lr, seed: a.seed, depth_weight: a.depth_weight };
        let steps = images.len().div_ceil(opts.batch_size);
        let pb = bar(steps * opts.epochs, a.quiet, "pretrain {bar:30} {pos}/{len} {msg} [{elapsed_precise}<{eta_precise}]");
        let (vm, head, losses) = vision::pretrain(&cfg, &images, &opts, |e, step, l| {
            pb.inc(1);
            pb.set_message(format!("epoch {} loss {l:.4}", e + 1));
            if step + 1 == steps && !a.quiet {
                eprintln!("pretrain-vision: epoch {} loss {l:.4}", e + 1);
            }
        })?;
        pb.finish();
        eprintln!("pretrain-vision: {} frames, loss per epoch {:?}", images.len(), losses);
        // Held out: frames of floor plans the backbone never saw.
        let scores = if a.score_trajectories > 0 {
            let held = render_labelled(&mut env, &a.data.episodes(&a.score_split, None)?, a.score_trajectories, a.frame_stride, &cfg, a.quiet);
            let scores = vision::score_cells(&Backbone::new(&cfg, var_builder(&vm))?, &head, &held)?;
            eprintln!(
                "pretrain-vision: {} object cells of {} {} frames: top-1 object class {:.3} (majority class {:.3}); dominant class of all cells {:.3}",
                scores.object_cells, scores.frames, a.score_split, scores.top1, scores.top1_majority, scores.dominant
            );
            if let (Some(mae), Some(constant)) = (scores.depth_mae, scores.depth_mae_constant) {
                eprintln!("pretrain-vision: cell depth error {mae:.3} m (a constant guess {constant:.3} m)");
            }
            Some(scores)
        } else {
            None
        };
        vm.save(a.out.join(checkpoint::BACKBONE_FILE))?;
        std::fs::write(a.out.join(BACKBONE_CONFIG), serde_json::to_string_pretty(&cfg)?)?;
        let report = PretrainReport {
            options: &opts,
            backbone: &cfg,
            trajectories: a.trajectories,
            frames: images.len(),
            epoch_losses: losses,
            held_out_split: &a.score_split,
            held_out: scores,
            seconds: start.elapsed().as_secs_f64(),
        };
        std::fs::write(a.out.join(PRETRAIN_REPORT), serde_json::to_string_pretty(&report)?)?;
    }
    let (_, _, backbone) = load_backbone(&a.out)?;
    for split in &a.cache {
        let mut episodes = a.data.episodes(split, a.cache_limit)?;
        if let Some((i, n)) = a.shard {
            episodes = shard_trajectories(episodes, i, n);
        }
        let dir = a.out.join("features").join(split);
        let pb = bar(episodes.len(), a.quiet, "features {prefix} {bar:30} {pos}/{len} [{elapsed_precise}<{eta_precise}]");
        pb.set_prefix(split.clone());
        let report = cache_features(&mut env, &backbone, &episodes, &dir, a.max_refused, |i, _| pb.set_position(i as u64 + 1))?;
        pb.finish();
        eprintln!("{split}: {} trajectories rendered into {}", report.rendered, dir.display());
        if !report.failed.is_empty() {
            let list: Vec<String> = report.failed.iter().map(|(id, e)| format!("{id}\t{e}")).collect();
            let path = dir.join(match a.shard {
                Some((i, n)) => format!("failed-{i}-of-{n}.tsv"),
                None => "failed.tsv".into(),
            });
            std::fs::write(&path, list.join("\n") + "\n")?;
            eprintln!("warning: {split}: {} trajectories could not be replayed (listed in {})", list.len(), path.display());
        }
        let cached = |e: &&Episode| FeatureStore::file_for(&dir, &traj_key(e)).exists();
        if let Some(ep) = episodes.iter().find(cached) {
            let diff = crate::train::frames::parity(&mut env, &backbone, ep, &dir)?;
            if diff != 0.0 {
                bail!("feature parity failed for {}: live and cached frame-0 features differ by {diff}", ep.id);
            }
            eprintln!("{split}: parity ok (live frame-0 features of {} equal the cache)", ep.id);
        }
    }
    Ok(())
}

/// The episodes of every `n`-th distinct trajectory starting at `i`: a trajectory's annotations share
/// one cache file, so they stay in one shard.
pub(crate) fn shard_trajectories(episodes: Vec<Episode>, i: usize, n: usize) -> Vec<Episode> {
    let mut index = std::collections::HashMap::new();
    episodes
        .into_iter()
        .filter(|ep| {
            let next = index.len();
            *index.entry(traj_key(ep)).or_insert(next) % n == i
        })
        .collect()
}

#[derive(Debug, Clone, Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub data: DataArgs,
    /// The pretrain-vision folder (backbone and cached features).
    #[arg(long)]
    pub vision: PathBuf,
    /// Run folder: epoch_NN/ checkpoints and `latest`.
    #[arg(long)]
    pub out: PathBuf,
    /// Model preset: cpu (default; d 128), cpu-wide (d 256) or et-base (d 768).
    #[arg(long, default_value = "cpu")]
    pub preset: String,
    #[arg(long, default_value = "train")]
    pub split: String,
    /// Validation splits (comma-separated; empty for none).
    #[arg(long, value_delimiter = ',', default_value = "valid_seen,valid_unseen")]
    pub valid: Vec<String>,
    #[arg(long, default_value_t = 20)]
    pub epochs: usize,
    /// Samples per epoch, drawn with replacement.
    #[arg(long, default_value_t = 30_000)]
    pub epoch_length: usize,
    #[arg(long, default_value_t = 8)]
    pub batch_size: usize,
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f64,
    #[arg(long, default_value_t = 0.33)]
    pub weight_decay: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Batches of similar length: each window of N batches is sorted by length before it is cut
    /// (1 = E.T.'s uniformly random batches). 1.6x the samples/s on ALFRED; losses average over padded
    /// B x T as E.T.'s do, so they read higher with less padding.
    #[arg(long, default_value_t = 16)]
    pub bucket_window: usize,
    /// Chance of a failed MoveAhead (the frame repeats, the move is not a target) before each expert
    /// step that faces an unreachable cell: shows the policy what bumping into something looks like.
    /// 0 = E.T.'s expert steps only.
    #[arg(long, default_value_t = 0.0)]
    pub failed_moves: f32,
    /// Corrective rollouts (`etclip corrective` folders) of the training trajectories to add to the
    /// expert samples, once per annotation; one pool, drawn from uniformly (repeatable).
    #[arg(long, value_name = "DIR")]
    pub corrective: Vec<PathBuf>,
    /// Keep a seeded subset of the corrective samples so that they are this share of the pool
    /// (default: all of them).
    #[arg(long, requires = "corrective")]
    pub corrective_share: Option<f64>,
    /// Corrective folders of valid splits (`etclip corrective --split valid_seen ...`), validated as
    /// the splits are: teacher-forced accuracy on the way back after a wrong move (repeatable).
    #[arg(long, value_name = "DIR")]
    pub valid_corrective: Vec<PathBuf>,
    /// Generated episodes (`etclip gen` folders) trained on beside the split: their episodes of the same
    /// split, features cached with `pretrain-vision --episodes DIR --cache SPLIT` into the same folder
    /// (repeatable).
    #[arg(long, value_name = "DIR")]
    pub extra_episodes: Vec<PathBuf>,
    /// Use at most N training episodes (spread over the split).
    #[arg(long)]
    pub limit: Option<usize>,
    /// Validation samples per split (the first ones; 0 = all).
    #[arg(long, default_value_t = 200)]
    pub valid_limit: usize,
    /// Continue from <out>/latest.
    #[arg(long)]
    pub resume: bool,
    /// ET-CLIP: the auxiliary object loss of this variant (src/train/clip_loss.rs says which weights each
    /// loss term reaches); CLIP is never run at inference and its weights stay out of the model file.
    #[arg(long, value_enum)]
    pub clip_variant: Option<Variant>,
    /// The CLIP folder (HF layout, e.g. from `etclip pretrain-clip`); not needed by `control`.
    #[arg(long, requires = "clip_variant")]
    pub clip: Option<PathBuf>,
    /// ET-CLIP's weight: L(obj) = alpha L_CLIP(obj) + (1 - alpha) L_ET(obj).
    #[arg(long, default_value_t = 0.5, requires = "clip_variant")]
    pub alpha: f64,
    /// Use only the episodes whose trajectory features are cached (after `pretrain-vision --cache-limit`).
    #[arg(long)]
    pub cached_only: bool,
    #[arg(long, short)]
    pub quiet: bool,
}

/// Samples of the episodes that have a plan and known targets, and the features of their trajectories.
fn dataset(name: &str, episodes: &[Episode], words: &WordVocab, features_dir: &Path, cached_only: bool) -> Result<Dataset> {
    let mut samples: Vec<Sample> = Vec::new();
    for ep in episodes {
        if cached_only && !FeatureStore::file_for(features_dir, &traj_key(ep)).exists() {
            continue;
        }
        match data::sample(ep, words) {
            Ok(s) => samples.push(s),
            Err(e) => eprintln!("warning: skipping {e}"),
        }
    }
    let features = FeatureStore::load(features_dir, &samples)
        .with_context(|| format!("split {name}: run `etclip pretrain-vision --cache {name}` first"))?;
    Ok(Dataset { name: name.to_string(), samples, features })
}

/// `<out>/episodes.txt`: the expert episodes trained on, one id a line, what `eval --episode-list` reads to
/// replay them closed loop (the fitting check).
fn write_episode_list(out: &Path, set: &Dataset) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let ids: Vec<&str> = set.samples.iter().map(|s| s.id.as_str()).collect();
    let path = out.join("episodes.txt");
    std::fs::write(&path, ids.join("\n") + "\n").with_context(|| format!("writing {}", path.display()))
}

pub fn train(a: &TrainArgs) -> Result<()> {
    if !(0.0..=1.0).contains(&a.failed_moves) {
        bail!("--failed-moves is a chance, between 0 and 1: got {}", a.failed_moves);
    }
    // Before the data loads (minutes on ALFRED train): a resume of another objective fails at once.
    if a.resume && a.out.join(checkpoint::LATEST_FILE).exists() {
        check_resumed_objective(a)?;
    }
    let (bb_cfg, bb_vm, _) = load_backbone(&a.vision)?;
    let mut train_eps = a.data.episodes(&a.split, a.limit)?;
    for dir in &a.extra_episodes {
        let extra = DataArgs { alfred_root: None, episodes: Some(dir.clone()) }.episodes(&a.split, None)?;
        if extra.is_empty() {
            bail!("--extra-episodes {}: no episodes of split {}", dir.display(), a.split);
        }
        eprintln!("train: {} episodes of {} from {}", extra.len(), a.split, dir.display());
        train_eps.extend(extra);
    }
    let words = WordVocab::build(&train_eps);
    let mut model = Config::preset(&a.preset, words.len()).map_err(anyhow::Error::msg)?;
    (model.vis_cells, model.vis_channels) = (bb_cfg.cells(), bb_cfg.feature_channels());
    let features = a.vision.join("features");
    let mut train_set = dataset(&a.split, &train_eps, &words, &features.join(&a.split), a.cached_only)?;
    write_episode_list(&a.out, &train_set)?;
    if !a.corrective.is_empty() {
        crate::train::corrective::command::mix_into(&a.corrective, a.corrective_share, a.seed, &a.vision, &train_eps, &words, &mut train_set)?;
    }
    if a.failed_moves > 0.0 {
        let mut env = start_env()?;
        let found = failed_moves::mark_blocked(env.sim(), &train_eps, &mut train_set.samples)
            .context("reading the floor plans' reachable grids for --failed-moves")?;
        eprintln!("train: {found} expert frames face an unreachable cell (failed moves at rate {})", a.failed_moves);
    }
    let mut valid = Vec::new();
    for split in a.valid.iter().filter(|s| !s.is_empty()) {
        let limit = (a.valid_limit > 0 && !a.cached_only).then_some(a.valid_limit);
        valid.push(dataset(split, &a.data.episodes(split, limit)?, &words, &features.join(split), a.cached_only)?);
    }
    for dir in &a.valid_corrective {
        valid.push(crate::train::corrective::command::valid_set(dir, &a.vision, &a.data, &words)?);
    }
    eprintln!(
        "train: {} samples ({} trajectories), {} words, preset {}",
        train_set.samples.len(),
        train_set.features.len(),
        words.len(),
        a.preset
    );
    let clip = match a.clip_variant {
        Some(variant) => Some(et_clip(a, variant, &model, &train_eps, &train_set, &features.join(&a.split))?),
        None => None,
    };
    let run = Run {
        clip: clip.as_ref(),
        model,
        options: TrainOptions {
            epochs: a.epochs,
            epoch_length: a.epoch_length,
            batch_size: a.batch_size,
            lr: a.lr,
            weight_decay: a.weight_decay,
            seed: a.seed,
            valid_limit: a.valid_limit,
            bucket_window: a.bucket_window,
            failed_moves: a.failed_moves,
        },
        words: &words,
        backbone: (&bb_cfg, &bb_vm),
        out_dir: a.out.clone(),
        resume: a.resume,
        show_progress: !a.quiet,
    };
    trainer::train(&run, &train_set, &valid)?;
    eprintln!("checkpoint: {}", checkpoint::resolve(&a.out)?.display());
    Ok(())
}

/// A resumed run keeps the objective it started with: `etclip.json` (or its absence, for E.T.) against
/// `--clip-variant` and `--alpha`.
fn check_resumed_objective(a: &TrainArgs) -> Result<()> {
    let path = a.out.join(clip_loss::SETTINGS_FILE);
    let found = match path.exists() {
        true => checkpoint::read_json::<clip_loss::Settings>(&path).map(|s| Some((s.variant, s.alpha)))?,
        false => None,
    };
    let asked = a.clip_variant.map(|v| (v, a.alpha));
    let show = |x: Option<(Variant, f64)>| x.map_or("none (E.T.)".to_string(), |(v, alpha)| format!("{} (alpha {alpha})", v.name()));
    if found != asked {
        bail!(
            "{}: --resume of a run trained with ET-CLIP variant {}, but {} was asked: resume with the same --clip-variant and --alpha, or use another --out",
            path.display(),
            show(found),
            show(asked)
        );
    }
    Ok(())
}

/// ET-CLIP's objective for `train`: the CLIP folder, and the interaction frames it sees, cached beside the
/// features (rendered once, for the trajectories not cached yet).
fn et_clip(a: &TrainArgs, variant: Variant, model: &Config, episodes: &[Episode], train_set: &Dataset, features_dir: &Path) -> Result<EtClip> {
    if !(0.0..=1.0).contains(&a.alpha) {
        bail!("--alpha is a weight between 0 and 1: got {}", a.alpha);
    }
    let folder = match (&a.clip, variant) {
        (Some(dir), _) => Some(crate::clip::ClipFolder::load(dir)?),
        (None, Variant::Control) => None,
        (None, _) => bail!("--clip-variant {}: give the CLIP folder with --clip", variant.name()),
    };
    let size = folder.as_ref().map(|f| f.config.vision_config.image_size);
    let settings = clip_loss::Settings { variant, alpha: a.alpha, clip: a.clip.clone() };
    std::fs::create_dir_all(&a.out)?;
    std::fs::write(a.out.join(clip_loss::SETTINGS_FILE), serde_json::to_string_pretty(&settings)? + "\n")?;
    let mut objective = EtClip::new(settings, folder, model.d_model, a.seed)?;
    if let (true, Some(size)) = (variant.needs_frames(), size) {
        let dir = clip_frames::dir_for(features_dir, size);
        let mut env = start_env()?;
        let pb = bar(0, a.quiet, "clip frames {bar:30} {pos}/{len} [{elapsed_precise}<{eta_precise}]");
        let n = ClipFrames::fill(&mut env, episodes, &train_set.samples, &dir, size, |i, n| {
            pb.set_length(n as u64);
            pb.set_position(i as u64);
        })?;
        pb.finish_and_clear();
        if n > 0 {
            eprintln!("train: cached the interaction frames of {n} trajectories at {size} px in {}", dir.display());
        }
        objective.set_frames(ClipFrames::load(&dir, &train_set.samples, size)?);
    }
    eprintln!("train: ET-CLIP {} (alpha {})", variant.name(), a.alpha);
    Ok(objective)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shard_takes_whole_trajectories() {
        let data = DataArgs { alfred_root: None, episodes: Some(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("episodes")) };
        let episodes = data.episodes("valid_seen", None).unwrap();
        let shards: Vec<Vec<Episode>> = (0..3).map(|i| shard_trajectories(episodes.clone(), i, 3)).collect();
        assert_eq!(shards.iter().map(Vec::len).sum::<usize>(), episodes.len());
        let keys = |s: &Vec<Episode>| s.iter().map(traj_key).collect::<std::collections::HashSet<_>>();
        let (a, b, c) = (keys(&shards[0]), keys(&shards[1]), keys(&shards[2]));
        assert!(!a.is_empty() && !b.is_empty() && !c.is_empty());
        assert!(a.is_disjoint(&b) && b.is_disjoint(&c) && a.is_disjoint(&c));
        assert!(episodes.len() > a.len() + b.len() + c.len(), "the embedded split has several annotations per trajectory");
    }
}
