//! Contrastive pretraining of a tiny CLIP on captioned stub renders (the stand-in for CLIP's web
//! pretraining), and its zero-shot test. Shots come from expert replays: whole frames captioned with the
//! objects in view, and crops around single objects captioned with what the crop shows ([`captions`]).
//! The zero-shot test asks, for each interaction frame of held-out episodes, which of the object words or
//! "none" the frame (and a crop around the interaction target) shows; the answer is the class of the
//! object the expert interacts with, E.T.'s object target.

use candle_core::{Device, Tensor, D};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};

use crate::agent::{Policy, Sight, Target};
use crate::clip::captions::{self, Finishes, Seen};
use crate::clip::{normalize, ClipConfig, ClipModel, ClipTokenizer};
use crate::env::AlfredEnv;
use crate::episode::Episode;
use crate::nn::{named_vars, AdamW, Mode, Rng};
use crate::policy::ExpertPolicy;
use crate::sim::{Frame, InstanceMap, SimError, Simulator};
use crate::vocab::{object_id_class, Action};

/// Objects a whole-frame caption names (the largest ones).
const OBJECTS_PER_CAPTION: usize = 3;
/// Object crops taken per kept frame.
const CROPS_PER_FRAME: usize = 2;

#[derive(Debug, thiserror::Error)]
pub enum PretrainError {
    #[error("episode {episode}: simulator: {source}")]
    Sim { episode: String, source: SimError },
    #[error("episode {episode}: {message}")]
    Plan { episode: String, message: String },
    #[error("tokenizer: {0}")]
    Tokenizer(String),
    #[error("CLIP: {0}")]
    Tensor(#[from] candle_core::Error),
}

/// Images at CLIP's input size (u8, channels first) with what each shows.
#[derive(Debug, Default)]
pub struct Shots {
    pub size: usize,
    pixels: Vec<u8>,
    pub objects: Vec<Vec<Seen>>,
}

impl Shots {
    pub fn new(size: usize) -> Self {
        Self { size, ..Self::default() }
    }

    pub fn len(&self) -> usize {
        self.objects.len()
    }

    pub fn is_empty(&self) -> bool {
        self.objects.is_empty()
    }

    fn push(&mut self, frame: &Frame, rect: Rect, objects: Vec<Seen>) {
        self.pixels.extend(resized(frame, rect, self.size));
        self.objects.push(objects);
    }

    /// CLIP-normalised pixels of shots `idx`.
    pub fn pixels(&self, idx: &[usize]) -> candle_core::Result<Tensor> {
        let n = 3 * self.size * self.size;
        let mut px = Vec::with_capacity(idx.len() * n);
        for &i in idx {
            px.extend(self.pixels[i * n..(i + 1) * n].iter().map(|&v| v as f32 / 255.0));
        }
        normalize(Tensor::from_vec(px, (idx.len(), 3, self.size, self.size), &Device::Cpu)?)
    }
}

/// The zero-shot test set: held-out interaction frames and target crops with the target's class.
#[derive(Debug, Default)]
pub struct Probes {
    pub frames: Shots,
    pub frame_class: Vec<usize>,
    pub crops: Shots,
    pub crop_class: Vec<usize>,
}

/// x0, y0, x1, y1 in pixels.
type Rect = (usize, usize, usize, usize);

/// The pixels of `rect` area-resized to size x size (channels first, u8).
fn resized(frame: &Frame, rect: Rect, size: usize) -> Vec<u8> {
    let (x0, y0, x1, y1) = rect;
    let (w, h) = (x1 - x0, y1 - y0);
    let mut rgb = Vec::with_capacity(w * h * 3);
    for y in y0..y1 {
        rgb.extend_from_slice(&frame.rgb[(y * frame.width + x0) * 3..(y * frame.width + x1) * 3]);
    }
    let sub = Frame { width: w, height: h, rgb };
    crate::vision::resize_area_chw(&sub, size).into_iter().map(|v| (v * 255.0).round() as u8).collect()
}

/// Bounding boxes of instance labels with at least [`captions::MIN_PIXELS`] pixels.
fn boxes(inst: &InstanceMap) -> std::collections::HashMap<u32, (Rect, usize)> {
    let mut out: std::collections::HashMap<u32, (Rect, usize)> = std::collections::HashMap::new();
    for (i, &l) in inst.labels.iter().enumerate() {
        let (x, y) = (i % inst.width, i / inst.width);
        let e = out.entry(l).or_insert(((x, y, x + 1, y + 1), 0));
        e.0 = (e.0 .0.min(x), e.0 .1.min(y), e.0 .2.max(x + 1), e.0 .3.max(y + 1));
        e.1 += 1;
    }
    out.retain(|_, (_, n)| *n >= captions::MIN_PIXELS);
    out
}

/// A square around `r` with a margin, inside the frame.
fn square_crop(r: Rect, width: usize, height: usize) -> Rect {
    let side = ((r.2 - r.0).max(r.3 - r.1) as f32 * 1.3).max(16.0).min(width.min(height) as f32) as usize;
    let place = |lo: usize, hi: usize, limit: usize| {
        let c = (lo + hi) / 2;
        let start = c.saturating_sub(side / 2).min(limit - side);
        (start, start + side)
    };
    let (x0, x1) = place(r.0, r.2, width);
    let (y0, y1) = place(r.1, r.3, height);
    (x0, y0, x1, y1)
}

/// Replay an episode's expert plan, calling `visit` with each frame, its instances and the objectId the
/// expert is about to interact with.
fn walk<S: Simulator>(
    env: &mut AlfredEnv<S>,
    episode: &Episode,
    mut visit: impl FnMut(usize, &Frame, &InstanceMap, Option<&str>),
) -> Result<(), PretrainError> {
    let sim_err = |source| PretrainError::Sim { episode: episode.id.clone(), source };
    let plan_err = |e: &dyn std::fmt::Display| PretrainError::Plan { episode: episode.id.clone(), message: e.to_string() };
    let mut expert = ExpertPolicy::new();
    expert.reset(episode).map_err(|e| plan_err(&e))?;
    env.reset(episode).map_err(sim_err)?;
    for t in 0.. {
        let obs = env.observe(Some(Sight::Rgb)).map_err(sim_err)?;
        let frame = obs.frame.cloned().expect("a sight renders the frame");
        let decision = expert.act(&obs).map_err(|e| plan_err(&e))?;
        let inst = env.sim().drawn_instances().map_err(sim_err)?;
        let target = match &decision.target {
            Some(Target::ObjectId(id)) => Some(id.as_str()),
            _ => None,
        };
        visit(t, &frame, &inst, target);
        if decision.action == Action::Stop || env.end().is_some() {
            break;
        }
        env.step(&decision).map_err(sim_err)?;
    }
    Ok(())
}

/// Training shots from every `stride`-th expert frame of `episodes`: the whole frame and crops around its
/// largest objects. Episodes the simulator cannot replay are returned with their error, not fatal.
pub fn collect_shots<S: Simulator>(
    env: &mut AlfredEnv<S>,
    episodes: &[&Episode],
    size: usize,
    stride: usize,
    finishes: &Finishes,
    mut progress: impl FnMut(usize, usize),
) -> (Shots, Vec<PretrainError>) {
    let mut shots = Shots::new(size);
    let mut failed = Vec::new();
    for (i, ep) in episodes.iter().enumerate() {
        let r = walk(env, ep, |t, frame, inst, _| {
            if t % stride.max(1) != 0 {
                return;
            }
            let whole = (0, 0, frame.width, frame.height);
            shots.push(frame, whole, captions::describe(frame, inst, whole, finishes, true, OBJECTS_PER_CAPTION));
            let mut objects: Vec<(Rect, usize)> = boxes(inst)
                .into_iter()
                .filter(|(l, _)| inst.ids[*l as usize].as_deref().and_then(object_id_class).is_some_and(|c| c != 0))
                .map(|(_, b)| b)
                .collect();
            objects.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
            for (rect, _) in objects.into_iter().take(CROPS_PER_FRAME) {
                let crop = square_crop(rect, frame.width, frame.height);
                shots.push(frame, crop, captions::describe(frame, inst, crop, finishes, false, 2));
            }
        });
        if let Err(e) = r {
            failed.push(e);
        }
        progress(i + 1, shots.len());
    }
    (shots, failed)
}

/// Zero-shot probes from the interaction frames of `episodes`.
pub fn collect_probes<S: Simulator>(env: &mut AlfredEnv<S>, episodes: &[&Episode], size: usize) -> (Probes, Vec<PretrainError>) {
    let mut p = Probes { frames: Shots::new(size), crops: Shots::new(size), ..Probes::default() };
    let mut failed = Vec::new();
    for ep in episodes {
        let r = walk(env, ep, |_, frame, inst, target| {
            let Some((id, class)) = target.and_then(|id| Some((id, object_id_class(id).filter(|&c| c != 0)?))) else { return };
            p.frames.push(frame, (0, 0, frame.width, frame.height), vec![]);
            p.frame_class.push(class);
            let label = inst.ids.iter().position(|i| i.as_deref() == Some(id));
            if let Some((rect, _)) = label.and_then(|l| boxes(inst).remove(&(l as u32))) {
                p.crops.push(frame, square_crop(rect, frame.width, frame.height), vec![]);
                p.crop_class.push(class);
            }
        });
        if let Err(e) = r {
            failed.push(e);
        }
    }
    (p, failed)
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PretrainOptions {
    pub epochs: usize,
    pub batch_size: usize,
    pub lr: f64,
    pub weight_decay: f64,
    pub seed: u64,
}

/// Zero-shot accuracy over the object words + "none".
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ZeroShot {
    pub frames: usize,
    pub frame_accuracy: f32,
    pub crops: usize,
    pub crop_accuracy: f32,
    /// 1 / (object words + 1).
    pub chance: f32,
    /// The share of the most frequent target class (always answering it).
    pub majority: f32,
}

impl std::fmt::Display for ZeroShot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "whole frame {:.3} ({} frames), target crop {:.3} ({} crops); chance {:.3}, majority class {:.3}",
            self.frame_accuracy, self.frames, self.crop_accuracy, self.crops, self.chance, self.majority
        )
    }
}

/// Predicted class per shot: argmax over [`captions::prompts`] (class order, 0 = none).
pub fn zero_shot_classes(model: &ClipModel, tok: &ClipTokenizer, shots: &Shots) -> Result<Vec<usize>, PretrainError> {
    let ids = tok.encode_batch(&captions::prompts()).map_err(PretrainError::Tokenizer)?;
    let text = model.text_features(&ids, &Mode::Eval)?;
    let mut out = Vec::with_capacity(shots.len());
    let idx: Vec<usize> = (0..shots.len()).collect();
    for chunk in idx.chunks(64) {
        let image = model.image_features(&shots.pixels(chunk)?, &Mode::Eval)?;
        out.extend(model.logits(&image, &text)?.argmax(D::Minus1)?.to_vec1::<u32>()?.into_iter().map(|b| b as usize));
    }
    Ok(out)
}

pub fn zero_shot(model: &ClipModel, tok: &ClipTokenizer, probes: &Probes) -> Result<ZeroShot, PretrainError> {
    let acc = |pred: &[usize], truth: &[usize]| {
        if truth.is_empty() { f32::NAN } else { pred.iter().zip(truth).filter(|(a, b)| a == b).count() as f32 / truth.len() as f32 }
    };
    let frames = zero_shot_classes(model, tok, &probes.frames)?;
    let crops = zero_shot_classes(model, tok, &probes.crops)?;
    let mut counts = std::collections::HashMap::new();
    for c in &probes.frame_class {
        *counts.entry(c).or_insert(0usize) += 1;
    }
    Ok(ZeroShot {
        frames: frames.len(),
        frame_accuracy: acc(&frames, &probes.frame_class),
        crops: crops.len(),
        crop_accuracy: acc(&crops, &probes.crop_class),
        chance: 1.0 / captions::prompts().len() as f32,
        majority: counts.values().max().map_or(f32::NAN, |&m| m as f32 / probes.frame_class.len() as f32),
    })
}

/// Train a fresh tiny CLIP on `shots` (a fresh caption per shot and epoch); `progress` gets
/// (epoch, step, steps per epoch, running mean loss) and may evaluate after each epoch.
pub fn pretrain(
    cfg: &ClipConfig,
    tok: &ClipTokenizer,
    shots: &Shots,
    opts: &PretrainOptions,
    mut progress: impl FnMut(&ClipModel, usize, usize, usize, f32),
) -> Result<(VarMap, ClipModel, Vec<f32>), PretrainError> {
    let vm = VarMap::new();
    let model = crate::clip::init_seeded(cfg, &vm, opts.seed)?;
    let mut opt = AdamW::new(named_vars(&vm), opts.lr, opts.weight_decay)?;
    let steps = shots.len().div_ceil(opts.batch_size);
    let mut losses = Vec::new();
    for epoch in 0..opts.epochs {
        let mut order: Vec<usize> = (0..shots.len()).collect();
        Rng::derived(opts.seed, &format!("clip-epoch{epoch}")).shuffle(&mut order);
        let mut words = Rng::derived(opts.seed, &format!("clip-captions{epoch}"));
        let (mut sum, mut n) = (0f32, 0usize);
        for (step, idx) in order.chunks(opts.batch_size).enumerate() {
            // Two shots with the same caption would be each other's negatives: keep the first.
            let mut seen = std::collections::HashSet::new();
            let (idx, texts): (Vec<usize>, Vec<String>) = idx
                .iter()
                .map(|&i| (i, captions::caption(&shots.objects[i], &mut words)))
                .filter(|(_, c)| seen.insert(c.clone()))
                .unzip();
            let ids = tok.encode_batch(&texts).map_err(PretrainError::Tokenizer)?;
            let mut rng = Rng::derived(opts.seed, &format!("clip-step{epoch}-{step}"));
            let (logits, _, _) = model.forward(&shots.pixels(&idx)?, &ids, &Mode::Train(&mut rng))?;
            let loss = ClipModel::contrastive_loss(&logits)?;
            opt.step(&loss.backward()?)?;
            sum += loss.to_scalar::<f32>()?;
            n += 1;
            progress(&model, epoch, step, steps, sum / n as f32);
        }
        losses.push(sum / n.max(1) as f32);
    }
    Ok((vm, model, losses))
}
