//! `etclip bench clip`: the training step time of each ET-CLIP variant over E.T.'s (the overhead ratio), on
//! one random batch shared by all, with the variants interleaved rep by rep so machine load hits them alike.
//! Figures are printed, never asserted.

use std::time::Instant;

use candle_core::{Device, Result, Tensor};
use candle_nn::VarMap;

use crate::clip::{captions, ClipConfig, ClipFolder, ClipTokenizer};
use crate::nn::{init_seeded, named_vars, var_builder, AdamW, Mode, Rng};
use crate::policy::et::{Config, EpisodicTransformer};
use crate::train::clip_frames::ClipFrames;
use crate::train::clip_loss::{EtClip, Settings, Variant};
use crate::train::data::{collate, FeatureStore, Sample};
use crate::train::loss::losses;

#[derive(Debug, Clone, clap::Args)]
pub struct BenchClipArgs {
    #[arg(long, default_value = "cpu")]
    pub preset: String,
    #[arg(long, default_value_t = 8)]
    pub batch_size: usize,
    /// Steps per trajectory (every 8th an interaction, about ALFRED's share).
    #[arg(long, default_value_t = 60)]
    pub steps: usize,
    #[arg(long, default_value_t = 7)]
    pub reps: usize,
}

impl BenchClipArgs {
    pub fn bench(&self, model: Config) -> ClipBench {
        ClipBench { model, batch_size: self.batch_size, steps: self.steps, interaction_every: 8, reps: self.reps }
    }
}

#[derive(Debug, Clone)]
pub struct ClipBench {
    pub model: Config,
    pub batch_size: usize,
    /// Steps per trajectory; every `interaction_every`-th is an interaction (ALFRED: about 1 in 8).
    pub steps: usize,
    pub interaction_every: usize,
    pub reps: usize,
}

/// One variant's training step: E.T. (`None`) or E.T. with an ET-CLIP objective.
struct Contender {
    name: &'static str,
    model: EpisodicTransformer,
    objective: Option<EtClip>,
    optim: AdamW,
    times: Vec<f64>,
}

fn tiny_clip(seed: u64) -> Result<ClipFolder> {
    let words = captions::caption_words();
    let tokenizer = ClipTokenizer::word_level(words.iter().map(String::as_str), 32).map_err(candle_core::Error::Msg)?;
    let config = ClipConfig::tiny(&tokenizer);
    let vars = VarMap::new();
    let model = crate::clip::init_seeded(&config, &vars, seed)?;
    Ok(ClipFolder { dir: "(bench)".into(), config, vars, model, tokenizer })
}

pub fn run(b: &ClipBench) -> Result<()> {
    let cfg = &b.model;
    let mut rng = Rng::new(7);
    let mut features = FeatureStore::default();
    let size = ClipConfig::tiny(&tiny_clip(0)?.tokenizer).vision_config.image_size;
    let samples: Vec<Sample> = (0..b.batch_size)
        .map(|i| {
            let key = format!("bench{i}");
            let f: Vec<f32> = (0..b.steps * cfg.vis_cells * cfg.vis_channels).map(|_| rng.uniform()).collect();
            features.insert(&key, &Tensor::from_vec(f, (b.steps, cfg.vis_cells, cfg.vis_channels), &Device::Cpu)?)?;
            let objects = (0..b.steps).map(|t| (t % b.interaction_every == b.interaction_every - 1).then(|| 1 + rng.below(81) as u32)).collect();
            let lang = (0..60).map(|_| rng.below(cfg.word_vocab) as u32).collect();
            let actions = (0..b.steps).map(|_| 4 + rng.below(13) as u32).collect();
            let progress = (1..=b.steps).map(|t| t as f32 / b.steps as f32).collect();
            Ok(Sample::expert(format!("{key}:0"), key, lang, actions, objects, progress, vec![0.0; b.steps]))
        })
        .collect::<Result<_>>()?;
    // The same random interaction frames for every objective.
    let frames = || {
        let mut store = ClipFrames::new(size);
        for s in &samples {
            let rows: Vec<u32> = (0..s.steps() as u32).filter(|&t| s.objects[t as usize].is_some()).collect();
            let mut px = Rng::derived(7, &s.traj_key);
            store.insert(&s.traj_key, &rows, (0..rows.len() * 3 * size * size).map(|_| px.below(256) as u8).collect());
        }
        store
    };
    let refs: Vec<&Sample> = samples.iter().collect();
    let (batch, targets) = collate(&refs, &features).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
    let interactions = targets.object_pos.dim(0)?;

    let mut contenders = Vec::new();
    for variant in [None].into_iter().chain(Variant::ALL.map(Some)) {
        let vm = VarMap::new();
        let model = EpisodicTransformer::new(cfg, var_builder(&vm))?;
        init_seeded(&vm, 1, Config::init_rule)?;
        let mut vars = named_vars(&vm);
        let objective = match variant {
            None => None,
            Some(v) => {
                let folder = v.uses_clip().then(|| tiny_clip(3)).transpose()?;
                let mut o = EtClip::new(Settings { variant: v, alpha: 0.5, clip: None }, folder, cfg.d_model, 1).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
                o.set_frames(frames());
                vars.extend(o.vars());
                Some(o)
            }
        };
        let optim = AdamW::new(vars, 1e-4, 0.33)?;
        contenders.push(Contender { name: variant.map_or("E.T.", Variant::name), model, objective, optim, times: vec![] });
    }
    for rep in 0..=b.reps {
        for c in contenders.iter_mut() {
            let start = Instant::now();
            let mut dropout = Rng::derived(1, &format!("dropout{rep}"));
            let out = c.model.forward(&batch, &mut Mode::Train(&mut dropout))?;
            let l = losses(&out, &targets)?;
            let total = match &c.objective {
                Some(o) => o.total(&out, &targets, &l, &refs, &mut Rng::new(rep as u64))?.0,
                None => l.total,
            };
            c.optim.step(&total.backward()?)?;
            if rep > 0 {
                c.times.push(start.elapsed().as_secs_f64()); // rep 0 warms up
            }
        }
    }
    println!(
        "ET-CLIP training step, batch {} x {} steps ({interactions} interaction frames at {size} px), E.T. preset d_model {}, tiny CLIP; median of {} interleaved reps:",
        b.batch_size, b.steps, cfg.d_model, b.reps
    );
    let median = |xs: &[f64]| {
        let mut v = xs.to_vec();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2] * 1e3
    };
    let base = median(&contenders[0].times);
    for c in &contenders {
        let ms = median(&c.times);
        println!("  {:8} {ms:8.1} ms/step  x{:.2}", c.name, ms / base);
    }
    Ok(())
}
