//! `etclip corrective`: fill a folder with corrective trajectories of a split.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;

use crate::episode::Episode;
use crate::policy::checkpoint::BACKBONE_FILE;
use crate::tokenize::WordVocab;
use crate::train::command::{load_backbone, shard_trajectories, start_env, DataArgs};
use crate::train::data::traj_key;
use crate::train::trainer::Dataset;

use crate::policy::et_policy::EtPolicy;

use super::rollout::{Learner, Noise, Perturb};
use super::store::{fingerprint, Manifest, Perturbation, MANIFEST_FILE};

#[derive(Debug, Clone, Args)]
pub struct CorrectiveArgs {
    #[command(flatten)]
    pub data: DataArgs,
    /// The pretrain-vision folder whose frozen backbone featurises the frames.
    #[arg(long)]
    pub vision: PathBuf,
    /// Split whose trajectories are rolled out.
    #[arg(long, default_value = "train")]
    pub split: String,
    /// Output folder (default: <vision>/features/<split>-corrective, with --policy <split>-dagger).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Corrective rollouts per trajectory.
    #[arg(long, default_value_t = 1)]
    pub per_trajectory: usize,
    /// Chance, per navigation step, of a random wrong navigation action (DART's noise).
    #[arg(long, default_value_t = 0.1)]
    pub noise: f32,
    /// DAgger instead of noise: a checkpoint (or run folder) whose own navigation actions are sent.
    #[arg(long, value_name = "CHECKPOINT")]
    pub policy: Option<PathBuf>,
    /// With --policy: chance, per navigation step, that the policy's action is sent (when it is not
    /// the expert's).
    #[arg(long, default_value_t = 0.5, requires = "policy")]
    pub beta: f32,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Roll out at most N episodes' trajectories (spread over the split as pretrain-vision's
    /// --cache-limit spreads them, so the same N picks the same trajectories).
    #[arg(long)]
    pub limit: Option<usize>,
    /// Only shard I of N of the trajectories, so that N processes fill one folder side by side.
    #[arg(long, value_parser = crate::args::parse_shard)]
    pub shard: Option<(usize, usize)>,
    #[arg(long, short)]
    pub quiet: bool,
}

pub fn corrective(a: &CorrectiveArgs) -> Result<()> {
    for (name, chance) in [("--noise", a.noise), ("--beta", a.beta)] {
        if !(0.0..=1.0).contains(&chance) {
            bail!("{name} is a chance, between 0 and 1: got {chance}");
        }
    }
    let (_, _, backbone) = load_backbone(&a.vision)?;
    let (perturbation, mut perturb, kind): (_, Box<dyn Perturb>, _) = match &a.policy {
        None => (Perturbation::Noise { chance: a.noise }, Box::new(Noise { chance: a.noise }), "corrective"),
        Some(path) => {
            let checkpoint = crate::policy::checkpoint::resolve(path)?;
            let policy = EtPolicy::load(&checkpoint).with_context(|| format!("--policy {}", path.display()))?;
            (Perturbation::Policy { checkpoint, beta: a.beta }, Box::new(Learner { policy: Box::new(policy), beta: a.beta }), "dagger")
        }
    };
    let dir = a.out.clone().unwrap_or_else(|| a.vision.join("features").join(format!("{}-{kind}", a.split)));
    let manifest = Manifest {
        split: a.split.clone(),
        perturbation,
        seed: a.seed,
        per_trajectory: a.per_trajectory,
        backbone: fingerprint(&a.vision.join(BACKBONE_FILE))?,
    };
    let mut episodes = a.data.episodes(&a.split, a.limit)?;
    // one annotation per trajectory: a rollout depends on the trajectory only
    let mut seen = std::collections::HashSet::new();
    episodes.retain(|e| seen.insert(traj_key(e)));
    if let Some((i, n)) = a.shard {
        episodes = shard_trajectories(episodes, i, n);
    }
    let dropped_file = dir.join(match a.shard {
        Some((i, n)) => format!("dropped-{i}-of-{n}.tsv"),
        None => "dropped.tsv".into(),
    });
    let mut env = start_env()?;
    let pb = crate::train::command::bar(episodes.len(), a.quiet, "corrective {bar:30} {pos}/{len} {msg} [{elapsed_precise}<{eta_precise}]");
    let start = Instant::now();
    let report = super::fill(&mut env, &backbone, &episodes, &dir, &manifest, perturb.as_mut(), &dropped_file, |i, r| {
        pb.set_position(i as u64);
        pb.set_message(format!("{} saved, {} dropped", r.complete, r.dropped.len()));
    })
    .with_context(|| format!("filling {}", dir.display()))?;
    pb.finish();
    let minutes = start.elapsed().as_secs_f64() / 60.0;
    eprintln!(
        "corrective: {} trajectories ({} done before, {} with nothing to correct); {} rollouts tried, {} completed the task and were saved ({:.1}%), {} dropped in all; {:.1} saved rollouts/min; {} steps, {} perturbed; into {}",
        episodes.len(),
        report.done_before,
        report.unusable,
        report.tried,
        report.complete,
        100.0 * report.complete as f64 / report.tried.max(1) as f64,
        report.dropped.len(),
        report.complete as f64 / minutes.max(1e-9),
        report.steps,
        report.perturbed,
        dir.display()
    );
    if !report.dropped.is_empty() {
        eprintln!("corrective: dropped rollouts are listed in {}", dropped_file.display());
    }
    Ok(())
}

/// `etclip train --corrective`: adds the corrective samples of `dirs` to `train`, all of them or a
/// subset drawn with `seed` so that they are `share` of the samples.
pub fn mix_into(dirs: &[PathBuf], share: Option<f64>, seed: u64, vision: &Path, episodes: &[Episode], words: &WordVocab, train: &mut Dataset) -> Result<()> {
    let expert = train.samples.len();
    for dir in dirs {
        let added = training_samples(dir, vision, episodes, words, train)?;
        eprintln!("train: {added} corrective samples from {}", dir.display());
    }
    if let Some(share) = share {
        if !(0.0..1.0).contains(&share) {
            bail!("--corrective-share is a share of the samples, in [0, 1): got {share}");
        }
        let (have, want) = (train.samples.len() - expert, (share / (1.0 - share) * expert as f64).round() as usize);
        if want > have {
            bail!("--corrective-share {share} needs {want} corrective samples beside {expert} expert ones, the folders hold {have}: roll out more (--per-trajectory)");
        }
        let mut keep: Vec<usize> = (expert..train.samples.len()).collect();
        crate::nn::Rng::derived(seed, "corrective_share").shuffle(&mut keep);
        let keep: std::collections::HashSet<usize> = keep.into_iter().take(want).collect();
        let mut i = 0;
        train.samples.retain(|_| {
            i += 1;
            i <= expert || keep.contains(&(i - 1))
        });
    }
    let corrective = train.samples.len() - expert;
    eprintln!("train: {:.1}% of the samples drawn are corrective ({corrective} of {})", 100.0 * corrective as f64 / train.samples.len().max(1) as f64, train.samples.len());
    Ok(())
}

/// The corrective samples of a valid split's folder as a validation set named `<split>-<perturbation>`
/// (only the trajectories rolled out there; each rollout once per annotation).
pub fn valid_set(dir: &Path, vision: &Path, data: &DataArgs, words: &WordVocab) -> Result<Dataset> {
    let manifest = Manifest::read(dir)?.with_context(|| format!("{}: no {MANIFEST_FILE}: run `etclip corrective` first", dir.display()))?;
    let kind = match manifest.perturbation {
        Perturbation::Noise { .. } => "corrective",
        Perturbation::Policy { .. } => "dagger",
    };
    let mut set = Dataset { name: format!("{}-{kind}", manifest.split), samples: vec![], features: Default::default() };
    let episodes = data.episodes(&manifest.split, None)?;
    let n = training_samples(dir, vision, &episodes, words, &mut set)?;
    eprintln!("train: validating on {n} corrective samples of {} ({})", manifest.split, dir.display());
    Ok(set)
}

/// Adds the corrective samples of `dir` for the training episodes to `train` (`etclip train
/// --corrective`); the folder's features must come from the backbone of `vision`. Returns how many.
pub fn training_samples(dir: &Path, vision: &Path, episodes: &[Episode], words: &WordVocab, train: &mut Dataset) -> Result<usize> {
    let manifest = Manifest::read(dir)?.with_context(|| format!("{}: no {MANIFEST_FILE}: run `etclip corrective` first", dir.display()))?;
    let backbone = fingerprint(&vision.join(BACKBONE_FILE))?;
    if manifest.backbone != backbone {
        bail!(
            "{}: field `backbone`: the rollouts were featurised by backbone {}, {} holds {backbone}; run `etclip corrective` again into a new folder",
            dir.join(MANIFEST_FILE).display(),
            manifest.backbone,
            vision.display()
        );
    }
    let samples = super::store::samples(dir, episodes, words, &mut train.features)?;
    let n = samples.len();
    train.samples.extend(samples);
    Ok(n)
}
