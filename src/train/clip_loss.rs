//! ET-CLIP's object objective ("ET tu, CLIP?", Byun et al. 2022): L(obj) = α·L_CLIP(obj) + (1−α)·L_ET(obj),
//! with E.T.'s other losses unchanged and CLIP never run at inference. The one place that says which
//! weights each loss term reaches, per variant (`etclip train --clip DIR --clip-variant NAME --alpha A`):
//!
//! | variant   | L_CLIP(obj) is                                                                                  | α·L_CLIP reaches                                                     | (1−α)·L_ET(obj) reaches |
//! |-----------|-------------------------------------------------------------------------------------------------|----------------------------------------------------------------------|-------------------------|
//! | `paper`   | cross-entropy of CLIP's logits (interaction frame vs the 82 prompts: object words + "nothing")  | CLIP's weights only (both towers, logit scale); no E.T. weight        | E.T.'s object path      |
//! | `control` | 0: no CLIP at all                                                                               | nothing                                                              | E.T.'s object path      |
//! | `shared`  | cross-entropy of CLIP's scale × cos(proj(E.T.'s object-head input), CLIP's frozen text embeddings of the 82 prompts) | E.T.'s weights upstream of the object head's input (all but the four `dec_*` heads) and `proj`; no CLIP weight | E.T.'s object path |
//! | `distill` | `paper`'s term + cross-entropy of E.T.'s object head against CLIP's (detached) distribution over the 82 prompts | CLIP's weights (first part); E.T.'s object path: all but `dec_action`, `dec_progress`, `dec_subgoal` (second part) | E.T.'s object path |
//!
//! "E.T.'s object path" is every E.T. weight the object logits depend on (all but `dec_action`,
//! `dec_progress`, `dec_subgoal`). [`reaches_et`] states the α·L_CLIP column for E.T.'s weights; the tests
//! check it against the gradients. `paper` gives E.T.'s weights exactly what `control` gives them: CLIP's term
//! has no path to them and AdamW updates each variable from its own gradient, so the two runs' E.T. weights
//! are bit-identical (tested); any gain of `paper` over E.T. is then the (1−α) reweighting. `shared` and
//! `distill` are the two ways for CLIP's knowledge to reach the weights used at inference: through E.T.'s
//! representation (`shared`), or through E.T.'s predictions (`distill`). In `shared` CLIP is frozen: its text
//! embeddings of the object words are the target space, and training them on 82 fixed prompts would only
//! turn the text tower into a classifier and forget its pretraining.
//!
//! Computed as E.T.'s total (object weight 1) + α·(L_CLIP − L_ET(obj)), so α = 0 gives E.T.'s loss exactly
//! and every variant computes E.T.'s part the same way. CLIP's and `proj`'s weights are training-only: they
//! live in a checkpoint's [`AUX_FILE`] (for `--resume`), never in its model file, and `eval` / `debug`
//! never read them.

use std::path::Path;

use candle_core::{Module, Result, Tensor, Var, D};
use candle_nn::{linear_no_bias, Linear, VarMap};
use serde::{Deserialize, Serialize};

use crate::clip::{captions, l2_normalize, ClipFolder, ClipModel};
use crate::nn::{named_vars, var_builder, Mode, Rng};
use crate::policy::et::Outputs;
use crate::train::clip_frames::ClipFrames;
use crate::train::data::{Sample, Targets};
use crate::train::loss::{object_loss, Losses};

/// CLIP's and `proj`'s weights in a checkpoint folder (training state only).
pub const AUX_FILE: &str = "clip_aux.safetensors";
/// What an ET-CLIP run used (`variant`, `alpha`, the CLIP folder), in the run folder.
pub const SETTINGS_FILE: &str = "etclip.json";

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    Paper,
    Control,
    Shared,
    Distill,
}

impl Variant {
    pub const ALL: [Variant; 4] = [Variant::Paper, Variant::Control, Variant::Shared, Variant::Distill];

    pub fn name(self) -> &'static str {
        match self {
            Variant::Paper => "paper",
            Variant::Control => "control",
            Variant::Shared => "shared",
            Variant::Distill => "distill",
        }
    }

    /// Whether the variant has a CLIP term at all (`control` is E.T. with its object loss reweighted).
    pub fn uses_clip(self) -> bool {
        self != Variant::Control
    }

    /// Whether CLIP sees frames (and so needs the interaction-frame cache).
    pub fn needs_frames(self) -> bool {
        matches!(self, Variant::Paper | Variant::Distill)
    }
}

/// The E.T. heads that only one other loss reads.
const HEADS: [&str; 4] = ["dec_action.", "dec_object.", "dec_progress.", "dec_subgoal."];

/// Whether α·L_CLIP's gradient reaches E.T. variable `name` (the table above).
pub fn reaches_et(variant: Variant, name: &str) -> bool {
    let head = HEADS.iter().find(|h| name.starts_with(**h));
    match variant {
        Variant::Paper | Variant::Control => false,
        Variant::Shared => head.is_none(),
        Variant::Distill => head.is_none_or(|h| *h == "dec_object."),
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Settings {
    pub variant: Variant,
    pub alpha: f64,
    /// The CLIP folder (none for `control`).
    pub clip: Option<std::path::PathBuf>,
}

/// The auxiliary object objective and its training-only weights.
pub struct EtClip {
    pub settings: Settings,
    /// CLIP and its weights (trained in `paper` and `distill`; none for `control`).
    clip: Option<(ClipModel, VarMap)>,
    /// `shared`'s projection of E.T.'s object-head input into CLIP's joint space.
    proj: Option<(Linear, VarMap)>,
    /// Token ids of the 82 prompts (class order).
    prompts: Vec<Vec<u32>>,
    /// `shared`: CLIP's frozen text embeddings of the prompts (normalised) and scale.
    frozen: Option<(Tensor, Tensor)>,
    frames: Option<ClipFrames>,
}

impl EtClip {
    /// `folder`: the CLIP (all variants but `control`); `d_model`: E.T.'s width; `seed` initialises `proj`.
    pub fn new(settings: Settings, folder: Option<ClipFolder>, d_model: usize, seed: u64) -> std::result::Result<Self, crate::clip::ClipError> {
        let Some(folder) = folder else {
            if settings.variant.uses_clip() {
                return Err(candle_core::Error::Msg(format!("ET-CLIP variant {} needs a CLIP folder", settings.variant.name())).into());
            }
            return Ok(Self { settings, clip: None, proj: None, prompts: vec![], frozen: None, frames: None });
        };
        let prompts = folder.tokenizer.encode_batch(&captions::prompts()).map_err(|message| crate::clip::ClipError::Tokenizer { path: folder.dir.clone(), message })?;
        let (mut proj, mut frozen) = (None, None);
        if settings.variant == Variant::Shared {
            let vm = VarMap::new();
            let lin = linear_no_bias(d_model, folder.config.projection_dim, var_builder(&vm).pp("proj"))?;
            crate::nn::init_seeded(&vm, seed, |_, dims| crate::nn::Init::Uniform(1.0 / (dims[1] as f32).sqrt()))?;
            proj = Some((lin, vm));
            let text = l2_normalize(&folder.model.text_features(&prompts, &Mode::Eval)?)?.detach();
            frozen = Some((text, folder.model.scale()?.detach()));
        }
        let clip = settings.variant.uses_clip().then_some((folder.model, folder.vars));
        Ok(Self { settings, clip, proj, prompts, frozen, frames: None })
    }

    pub fn set_frames(&mut self, frames: ClipFrames) {
        self.frames = Some(frames);
    }

    /// The weights the optimiser also trains, named apart from E.T.'s (`clip.`, `proj.`).
    pub fn vars(&self) -> Vec<(String, Var)> {
        let mut out = Vec::new();
        if let Some((_, vm)) = self.clip.as_ref().filter(|_| self.settings.variant.needs_frames()) {
            out.extend(named_vars(vm).into_iter().map(|(n, v)| (format!("clip.{n}"), v)));
        }
        if let Some((_, vm)) = &self.proj {
            out.extend(named_vars(vm));
        }
        out
    }

    /// CLIP's logits over the prompts for the batch's interaction frames, (K, 82).
    fn clip_logits(&self, samples: &[&Sample], mode: &Mode) -> Result<Tensor> {
        let frames = self.frames.as_ref().ok_or_else(|| candle_core::Error::Msg("ET-CLIP: no interaction frames loaded".into()))?;
        let pixels = frames.batch(samples).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        let (clip, _) = self.clip.as_ref().expect("a variant that sees frames has a CLIP");
        let image = clip.image_features(&pixels, mode)?;
        let text = clip.text_features(&self.prompts, mode)?;
        clip.logits(&image, &text)
    }

    /// L_CLIP(obj) for a batch (a scalar; 0 for `control` and for batches without interactions).
    pub fn aux_loss(&self, out: &Outputs, tg: &Targets, samples: &[&Sample], rng: &mut Rng) -> Result<Tensor> {
        let zero = || Tensor::zeros((), out.object.dtype(), out.object.device());
        if !self.settings.variant.uses_clip() || tg.object_pos.dim(0)? == 0 {
            return zero();
        }
        let mode = Mode::Train(rng);
        let ce = |logits: &Tensor| candle_nn::loss::cross_entropy(logits, &tg.object_cls);
        match self.settings.variant {
            Variant::Control => zero(),
            Variant::Paper => ce(&self.clip_logits(samples, &mode)?),
            Variant::Shared => {
                let (b, t, d) = out.object_input.dims3()?;
                let rows = out.object_input.reshape((b * t, d))?.index_select(&tg.object_pos, 0)?;
                let (lin, _) = self.proj.as_ref().expect("shared has proj");
                let (text, scale) = self.frozen.as_ref().expect("shared has frozen text");
                ce(&l2_normalize(&lin.forward(&rows)?)?.matmul(&text.t()?)?.broadcast_mul(scale)?)
            }
            Variant::Distill => {
                let logits = self.clip_logits(samples, &mode)?;
                let teacher = candle_nn::ops::softmax(&logits.detach(), D::Minus1)?;
                let c = out.object.dim(D::Minus1)?;
                let student = out.object.reshape(((), c))?.index_select(&tg.object_pos, 0)?;
                let soft = (teacher * candle_nn::ops::log_softmax(&student, D::Minus1)?)?.sum(D::Minus1)?.neg()?.mean_all()?;
                ce(&logits)? + soft
            }
        }
    }

    /// The training loss: E.T.'s `total` + α·(L_CLIP − L_ET(obj)); also L_CLIP's value.
    pub fn total(&self, out: &Outputs, tg: &Targets, l: &Losses, samples: &[&Sample], rng: &mut Rng) -> Result<(Tensor, f32)> {
        let aux = self.aux_loss(out, tg, samples, rng)?;
        let value = aux.to_scalar::<f32>()?;
        let total = (&l.total + ((aux - object_loss(out, tg)?)? * self.settings.alpha)?)?;
        Ok((total, value))
    }

    /// Save the training-only weights into a checkpoint folder (none for `control`).
    pub fn save(&self, dir: &Path) -> Result<()> {
        if self.vars().is_empty() {
            return Ok(());
        }
        let vm = VarMap::new();
        {
            let mut data = vm.data().lock().expect("VarMap lock poisoned");
            for (name, var) in self.vars() {
                data.insert(name, var);
            }
        }
        vm.save(dir.join(AUX_FILE))
    }

    /// Restore them (on `--resume`).
    pub fn load(&self, dir: &Path) -> Result<()> {
        if self.vars().is_empty() {
            return Ok(());
        }
        let path = dir.join(AUX_FILE);
        let map = candle_core::safetensors::load(&path, &candle_core::Device::Cpu)?;
        for (name, var) in self.vars() {
            let t = map.get(&name).ok_or_else(|| candle_core::Error::Msg(format!("{}: missing tensor {name}", path.display())))?;
            var.set(t)?;
        }
        Ok(())
    }
}
