//! CLIP (Radford et al. 2021) in candle, trainable end to end, in Hugging Face's layout: `config.json`
//! fields ([`config`]), tensor names of `openai/clip-vit-base-patch32`'s `model.safetensors` and its
//! `tokenizer.json` ([`tokenizer`]), so a real model folder loads by path. The towers are
//! [`vision_model`] and [`text_model`] over one pre-LN [`encoder`]; norms and softmax come from
//! [`crate::nn`] and follow the [`Mode`] (candle-transformers' CLIP has fused kernels with no backward
//! and constants where HF has parameters: rust_stack.md §4).
//!
//! A model folder holds `config.json`, `model.safetensors` and `tokenizer.json`; [`ClipFolder`] loads one.
//! [`pixels`] makes HF's `CLIPImageProcessor` input from frames ([`image`]: PIL's bicubic resize, to the bit).
//! `etclip pretrain-clip` ([`crate::train::clip_pretrain`], above this room) writes such a folder for a tiny CLIP trained on captioned stub
//! renders ([`captions`]).

pub mod captions;
pub mod config;
pub mod encoder;
pub mod image;
pub mod text_model;
pub mod tokenizer;
pub mod vision_model;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Module, Result, Tensor, D};
use candle_nn::{linear_no_bias, Init, Linear, VarBuilder, VarMap};

pub use config::{Activation, ClipConfig, ClipTextConfig, ClipVisionConfig};
use text_model::ClipTextTransformer;
pub use tokenizer::ClipTokenizer;
use vision_model::ClipVisionTransformer;

use crate::nn::Mode;
use crate::sim::Frame;

pub const CONFIG_FILE: &str = "config.json";
pub const WEIGHTS_FILE: &str = "model.safetensors";
pub const TOKENIZER_FILE: &str = "tokenizer.json";

/// OpenAI CLIP's pixel normalisation (HF `OPENAI_CLIP_MEAN` / `OPENAI_CLIP_STD`).
pub const PIXEL_MEAN: [f32; 3] = [0.481_454_66, 0.457_827_5, 0.408_210_73];
pub const PIXEL_STD: [f32; 3] = [0.268_629_54, 0.261_302_58, 0.275_777_11];

#[derive(Debug, Clone)]
pub struct ClipModel {
    text_model: ClipTextTransformer,
    vision_model: ClipVisionTransformer,
    visual_projection: Linear,
    text_projection: Linear,
    logit_scale: Tensor,
    cfg: ClipConfig,
}

impl ClipModel {
    pub fn new(cfg: &ClipConfig, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            text_model: ClipTextTransformer::new(&cfg.text_config, vb.pp("text_model"))?,
            vision_model: ClipVisionTransformer::new(&cfg.vision_config, vb.pp("vision_model"))?,
            visual_projection: linear_no_bias(cfg.vision_config.hidden_size, cfg.projection_dim, vb.pp("visual_projection"))?,
            text_projection: linear_no_bias(cfg.text_config.hidden_size, cfg.projection_dim, vb.pp("text_projection"))?,
            logit_scale: vb.get_with_hints((), "logit_scale", Init::Const(cfg.logit_scale_init_value))?,
            cfg: cfg.clone(),
        })
    }

    pub fn config(&self) -> &ClipConfig {
        &self.cfg
    }

    /// Projected image embeddings (N, projection_dim), not normalised (HF `get_image_features`).
    pub fn image_features(&self, pixels: &Tensor, mode: &Mode) -> Result<Tensor> {
        self.visual_projection.forward(&self.vision_model.forward(pixels, mode)?)
    }

    /// Projected text embeddings (N, projection_dim), not normalised (HF `get_text_features`).
    pub fn text_features(&self, ids: &[Vec<u32>], mode: &Mode) -> Result<Tensor> {
        self.text_projection.forward(&self.text_model.forward(ids, mode)?)
    }

    /// exp(logit_scale): the inverse temperature of the similarity logits.
    pub fn scale(&self) -> Result<Tensor> {
        self.logit_scale.exp()
    }

    /// Logits between L2-normalised embeddings: (N_images, N_texts), HF's `logits_per_image`.
    pub fn logits(&self, image_embeds: &Tensor, text_embeds: &Tensor) -> Result<Tensor> {
        let sim = l2_normalize(image_embeds)?.matmul(&l2_normalize(text_embeds)?.t()?)?;
        sim.broadcast_mul(&self.scale()?)
    }

    /// HF `CLIPModel.forward`: (logits_per_image, normalised image embeds, normalised text embeds).
    pub fn forward(&self, pixels: &Tensor, ids: &[Vec<u32>], mode: &Mode) -> Result<(Tensor, Tensor, Tensor)> {
        let image = l2_normalize(&self.image_features(pixels, mode)?)?;
        let text = l2_normalize(&self.text_features(ids, mode)?)?;
        let logits = image.matmul(&text.t()?)?.broadcast_mul(&self.scale()?)?;
        Ok((logits, image, text))
    }

    /// CLIP's symmetric contrastive loss over a batch of matching (image i, text i) pairs, given
    /// `logits_per_image`: the mean of the image->text and text->image cross-entropies.
    pub fn contrastive_loss(logits: &Tensor) -> Result<Tensor> {
        let n = logits.dim(0)?;
        let targets = Tensor::arange(0u32, n as u32, logits.device())?;
        let i2t = candle_nn::loss::cross_entropy(logits, &targets)?;
        let t2i = candle_nn::loss::cross_entropy(&logits.t()?, &targets)?;
        (i2t + t2i)? / 2.0
    }
}

/// x / ||x|| over the last dimension.
pub fn l2_normalize(x: &Tensor) -> Result<Tensor> {
    x.broadcast_div(&x.sqr()?.sum_keepdim(D::Minus1)?.sqrt()?)
}

/// HF's `CLIPPreTrainedModel._init_weights` (factor 1), drawn uniform with the same standard deviations
/// from [`crate::nn`]'s seeded generators; LayerNorms 1 / 0, biases 0, `logit_scale` its config value
/// (set by [`init_seeded`]).
pub fn init_rule(cfg: &ClipConfig) -> impl Fn(&str, &[usize]) -> crate::nn::Init + '_ {
    move |name, _dims| {
        use crate::nn::Init as I;
        let uniform = |std: f64| I::Uniform((std * 3f64.sqrt()) as f32);
        let (t, v) = (&cfg.text_config, &cfg.vision_config);
        let tower = if name.starts_with("text_model.") {
            Some((t.hidden_size, t.num_hidden_layers))
        } else if name.starts_with("vision_model.") {
            Some((v.hidden_size, v.num_hidden_layers))
        } else {
            None
        };
        let leaf = name.rsplit('.').next().unwrap_or(name);
        if name == "logit_scale" || leaf == "bias" {
            return I::Zeros;
        }
        if name.contains("norm") {
            return I::Ones;
        }
        match (name, tower) {
            ("visual_projection.weight", _) => uniform((v.hidden_size as f64).powf(-0.5)),
            ("text_projection.weight", _) => uniform((t.hidden_size as f64).powf(-0.5)),
            (_, Some((d, layers))) => {
                let (d, l) = (d as f64, layers as f64);
                if name.ends_with("class_embedding") {
                    uniform(d.powf(-0.5))
                } else if name.contains("embedding") {
                    uniform(0.02)
                } else if name.contains("out_proj") {
                    uniform(d.powf(-0.5))
                } else if name.contains("_proj") || name.contains("fc2") {
                    uniform(d.powf(-0.5) * (2.0 * l).powf(-0.5))
                } else if name.contains("fc1") {
                    uniform((2.0 * d).powf(-0.5))
                } else {
                    uniform(0.02)
                }
            }
            _ => uniform(0.02),
        }
    }
}

/// A fresh CLIP in `vm`, seeded: [`init_rule`], then `logit_scale` = its config value.
pub fn init_seeded(cfg: &ClipConfig, vm: &VarMap, seed: u64) -> Result<ClipModel> {
    let model = ClipModel::new(cfg, crate::nn::var_builder(vm))?;
    crate::nn::init_seeded(vm, seed, init_rule(cfg))?;
    let data = vm.data().lock().expect("VarMap lock poisoned");
    data["logit_scale"].set(&Tensor::new(cfg.logit_scale_init_value as f32, &Device::Cpu)?)?;
    Ok(model)
}

#[derive(Debug, thiserror::Error)]
pub enum ClipError {
    #[error(transparent)]
    Config(#[from] config::ConfigError),
    #[error("{}: {message}", path.display())]
    Tokenizer { path: PathBuf, message: String },
    #[error("{}: tensor `{name}`: {message}", path.display())]
    Weights { path: PathBuf, name: String, message: String },
    #[error("CLIP: {0}")]
    Tensor(#[from] candle_core::Error),
}

/// Set every variable of `vm` from a safetensors file by name (any dtype, read as the variable's);
/// tensors the model does not have (e.g. `position_ids` buffers in older HF files) are ignored.
pub fn load_weights(vm: &VarMap, path: &Path) -> std::result::Result<(), ClipError> {
    let err = |name: &str, message: String| ClipError::Weights { path: path.into(), name: name.into(), message };
    let tensors: HashMap<String, Tensor> = candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| err("*", e.to_string()))?;
    for (name, var) in crate::nn::named_vars(vm) {
        let t = tensors.get(&name).ok_or_else(|| err(&name, "missing from the file".into()))?;
        if t.shape() != var.shape() {
            return Err(err(&name, format!("shape {:?} in the file, the config needs {:?}", t.dims(), var.dims())));
        }
        var.set(&t.to_dtype(var.dtype())?)?;
    }
    Ok(())
}

/// A CLIP model folder (HF layout): config, trainable weights and tokenizer.
pub struct ClipFolder {
    pub dir: PathBuf,
    pub config: ClipConfig,
    pub vars: VarMap,
    pub model: ClipModel,
    pub tokenizer: ClipTokenizer,
}

impl ClipFolder {
    pub fn load(dir: &Path) -> std::result::Result<Self, ClipError> {
        let config = ClipConfig::load(&dir.join(CONFIG_FILE))?;
        let vars = VarMap::new();
        let model = ClipModel::new(&config, crate::nn::var_builder(&vars))?;
        load_weights(&vars, &dir.join(WEIGHTS_FILE))?;
        let tokenizer = ClipTokenizer::load(&dir.join(TOKENIZER_FILE), &config.text_config)?;
        Ok(Self { dir: dir.into(), config, vars, model, tokenizer })
    }

    /// Write config, weights (`vars`) and tokenizer into `dir`.
    pub fn save(dir: &Path, config: &ClipConfig, vars: &VarMap, tokenizer: &ClipTokenizer) -> std::result::Result<(), ClipError> {
        std::fs::create_dir_all(dir).map_err(|e| ClipError::Weights { path: dir.into(), name: "*".into(), message: e.to_string() })?;
        config.save(&dir.join(CONFIG_FILE))?;
        vars.save(dir.join(WEIGHTS_FILE))?;
        tokenizer.save(&dir.join(TOKENIZER_FILE))
    }
}

/// Frames as CLIP's input, HF `CLIPImageProcessor`'s `pixel_values` (N, 3, `size`, `size`): [`image::resize_crop`],
/// x 1/255, normalised with [`PIXEL_MEAN`] / [`PIXEL_STD`].
pub fn pixels(frames: &[&Frame], size: usize) -> Result<Tensor> {
    let data = frames.iter().flat_map(|f| image::resize_crop(f, size)).map(|v| v as f32 / 255.0).collect();
    normalize(Tensor::from_vec(data, (frames.len(), 3, size, size), &Device::Cpu)?)
}

/// (N, 3, S, S) in [0, 1] -> CLIP-normalised.
pub fn normalize(images: Tensor) -> Result<Tensor> {
    let mean = Tensor::new(&PIXEL_MEAN, &Device::Cpu)?.reshape((1, 3, 1, 1))?;
    let std = Tensor::new(&PIXEL_STD, &Device::Cpu)?.reshape((1, 3, 1, 1))?;
    images.broadcast_sub(&mean)?.broadcast_div(&std)
}
