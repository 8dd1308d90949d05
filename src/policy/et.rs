//! Episodic Transformer (E.T.) for ALFRED, with an exact incremental key/value cache for closed-loop use.
//!
//! - Paper: A. Pashevich, C. Schmid, C. Sun, "Episodic Transformer for Vision-and-Language Navigation",
//!   ICCV 2021, <https://arxiv.org/abs/2105.06453>.
//! - Reference implementation, pinned at alexpashevich/E.T. e3cd4519: `alfred/model/transformer.py` (agent,
//!   heads), `alfred/nn/enc_lang.py`, `alfred/nn/enc_visual.py` (`FeatureFlat`), `alfred/nn/enc_vl.py`,
//!   `alfred/nn/encodings.py` (`PosEncoding`, `PosLangEncoding`), `alfred/nn/dec_object.py`,
//!   `alfred/utils/model_util.py` (`generate_attention_mask`).
//!
//! Token sequence: `[language (L) | frames (T) | actions (T)]`. Language attends to language; frame t and
//! action t attend to all language, frames 0..=t and action t-1 only. Frame t and action t share the time
//! index `len_lang + t`. Predictions are read from the frame tokens.
//!
//! Because nothing attends to a later time index, [`EpisodicTransformer::step`] reproduces
//! [`EpisodicTransformer::forward`] on the same prefix while computing only the two new tokens per step
//! (frame t and action t-1); the released E.T. re-encodes the whole episode at every step instead.
//!
//! Deviations, kept small on purpose:
//! - Visual features come from this crate's small backbone (`crate::vision`), stored channels-last as
//!   `[cells, channels]` per frame, so `FeatureFlat`'s 1x1 convolutions are per-cell linear maps.
//! - `FeatureFlat`'s BatchNorm layers are a learned per-channel affine (BN in eval mode with identity
//!   running statistics): features are frozen and batches are small, so batch statistics buy nothing here.
//! - Attention projections are one `in_proj` linear as in `torch.nn.MultiheadAttention`, under candle names.

use candle_core::{Device, Module, Result, Tensor, D};
use candle_nn::{embedding, Embedding, VarBuilder};
use serde::{Deserialize, Serialize};

use crate::nn::{AttnMask, Init, LayerNorm, Linear, Mode};

/// Additive mask value for blocked attention (finite: a fully masked row would otherwise give NaN).
const BLOCKED: f32 = -1e9;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Config {
    pub d_model: usize,
    pub n_heads: usize,
    /// Layers of the language encoder (`encoder_lang.layers`).
    pub lang_layers: usize,
    /// Layers of the multimodal encoder (`encoder_layers`).
    pub vl_layers: usize,
    /// Feed-forward width; E.T. uses `d_model`.
    pub ffn_dim: usize,
    /// Word vocabulary size (built from the train split).
    pub word_vocab: usize,
    /// Action vocabulary size (E.T.'s 17 tokens, specials included).
    pub n_actions: usize,
    /// Object classes (E.T.'s 82, index 0 = None).
    pub n_object_classes: usize,
    /// Backbone feature channels per cell.
    pub vis_channels: usize,
    /// Backbone feature cells per frame (height x width).
    pub vis_cells: usize,
    /// Channel widths of `FeatureFlat`'s two 1x1 convolutions.
    pub flat_hidden: [usize; 2],
    /// Length of the sinusoidal tables: language positions, and language + time positions.
    pub max_lang_pos: usize,
    pub max_pos: usize,
    pub dropout_vis: f32,
    pub dropout_lang: f32,
    pub dropout_emb: f32,
    pub dropout_encoder: f32,
    pub ln_eps: f32,
}

impl Config {
    /// E.T. as published (alexpashevich/E.T.: alfred/config.py): demb 768, 12 heads, 2 + 2 layers, FFN 768,
    /// 512x7x7 visual features.
    pub fn et_base(word_vocab: usize) -> Self {
        Self {
            d_model: 768,
            n_heads: 12,
            lang_layers: 2,
            vl_layers: 2,
            ffn_dim: 768,
            word_vocab,
            n_actions: 17,
            n_object_classes: 82,
            vis_channels: 512,
            vis_cells: 49,
            flat_hidden: [256, 64],
            max_lang_pos: 2000,
            max_pos: 1250,
            dropout_vis: 0.3,
            dropout_lang: 0.0,
            dropout_emb: 0.0,
            dropout_encoder: 0.1,
            ln_eps: 1e-5,
        }
    }

    /// The default: E.T.'s shape at a width a 2-core CPU trains in hours (d 128, 4 heads, FFN = d).
    pub fn cpu(word_vocab: usize) -> Self {
        Self {
            d_model: 128,
            n_heads: 4,
            ffn_dim: 128,
            vis_channels: crate::vision::FEATURE_CHANNELS,
            vis_cells: crate::vision::FEATURE_CELLS,
            flat_hidden: [32, 16],
            ..Self::et_base(word_vocab)
        }
    }

    /// Twice the CPU preset's width (d 256, 8 heads, FFN 512): between cpu and et-base, for when the
    /// cpu preset stops fitting its own training episodes.
    pub fn cpu_wide(word_vocab: usize) -> Self {
        Self { d_model: 256, n_heads: 8, ffn_dim: 512, ..Self::cpu(word_vocab) }
    }

    /// A preset by the name `--preset` takes; the error lists the names.
    pub fn preset(name: &str, word_vocab: usize) -> std::result::Result<Self, String> {
        match name {
            "cpu" => Ok(Self::cpu(word_vocab)),
            "cpu-wide" => Ok(Self::cpu_wide(word_vocab)),
            "et-base" => Ok(Self::et_base(word_vocab)),
            _ => Err(format!("unknown preset {name:?} (cpu, cpu-wide, et-base)")),
        }
    }

    /// E.T.'s initialisation (base.py / transformer.py `init_weights`): embeddings and the action
    /// decoder uniform ±0.1, attention input projections Xavier-uniform, other weights PyTorch's default
    /// uniform ±1/sqrt(fan_in), biases zero, norm scales one.
    pub fn init_rule(name: &str, dims: &[usize]) -> Init {
        if name.ends_with("bias") {
            Init::Zeros
        } else if name.contains("norm") || name.contains(".bn") {
            Init::Ones
        } else if name.contains("emb_") || name.starts_with("dec_action.") {
            Init::Uniform(0.1)
        } else if name.contains("in_proj") {
            Init::Uniform((6.0 / (dims[0] + dims[1]) as f32).sqrt())
        } else {
            Init::Uniform(1.0 / (dims[dims.len() - 1] as f32).sqrt())
        }
    }
}

/// Sinusoidal table (encodings.py): pe[p, 2i] = sin(p / 10000^(2i/d)), pe[p, 2i+1] = cos(..), divided by
/// sqrt(d) as E.T. does before adding it.
fn sinusoid_table(len: usize, d: usize) -> Result<Tensor> {
    let mut pe = vec![0f32; len * d];
    for p in 0..len {
        for i in (0..d).step_by(2) {
            let angle = p as f64 * (-(10000f64.ln()) * i as f64 / d as f64).exp();
            pe[p * d + i] = angle.sin() as f32;
            if i + 1 < d {
                pe[p * d + i + 1] = angle.cos() as f32;
            }
        }
    }
    Tensor::from_vec(pe, (len, d), &Device::Cpu)? / (d as f64).sqrt()
}

/// Multi-head self-attention; queries are pre-scaled by 1/sqrt(d_head) as in PyTorch. A full sequence goes
/// through the fused kernel (`Mode::attention`); the cached step attends per token with its own keys.
#[derive(Debug, Clone)]
struct Attention {
    in_proj: Linear,
    out_proj: Linear,
    n_heads: usize,
    dropout: f32,
}

impl Attention {
    fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        let d = cfg.d_model;
        Ok(Self {
            in_proj: Linear::new(d, 3 * d, vb.pp("in_proj"))?,
            out_proj: Linear::new(d, d, vb.pp("out_proj"))?,
            n_heads: cfg.n_heads,
            dropout: cfg.dropout_encoder,
        })
    }

    /// Self-attention over a whole sequence (B, S, D) -> (B, S, D).
    fn forward(&self, x: &Tensor, mask: Option<&AttnMask>, mode: &mut Mode) -> Result<Tensor> {
        let qkv = self.in_proj.forward(x, mode)?;
        let heads = mode.attention(&qkv, self.n_heads, mask.cloned(), self.dropout)?;
        self.out_proj.forward(&heads, mode)
    }

    /// Inference: (B, S, D) -> q, k, v each (B, H, S, D/H), detached (a cache outlives its step).
    fn qkv(&self, x: &Tensor) -> Result<(Tensor, Tensor, Tensor)> {
        let (b, s, d) = x.dims3()?;
        let dh = d / self.n_heads;
        let qkv = self.in_proj.forward(x, &Mode::Eval)?.reshape((b, s, 3, self.n_heads, dh))?.permute((2, 0, 3, 1, 4))?;
        let q = (qkv.get(0)?.contiguous()? / (dh as f64).sqrt())?;
        Ok((q.detach(), qkv.get(1)?.contiguous()?.detach(), qkv.get(2)?.contiguous()?.detach()))
    }

    /// Inference: attention of q over (k, v), heads concatenated but not yet projected; -> (B, Sq, D).
    fn attend(&self, q: &Tensor, k: &Tensor, v: &Tensor) -> Result<Tensor> {
        let p = candle_nn::ops::softmax_last_dim(&q.matmul(&k.t()?)?)?;
        let (b, h, sq, dh) = q.dims4()?;
        p.matmul(v)?.transpose(1, 2)?.reshape((b, sq, h * dh))
    }

    /// Inference: the output projection of [`Self::attend`]'s heads.
    fn project(&self, heads: &Tensor) -> Result<Tensor> {
        self.out_proj.forward(heads, &Mode::Eval)
    }
}

/// `torch.nn.TransformerEncoderLayer` as of torch 1.7: post-LN, ReLU, dropout on attention and FFN.
#[derive(Debug, Clone)]
struct EncoderLayer {
    self_attn: Attention,
    linear1: Linear,
    linear2: Linear,
    norm1: LayerNorm,
    norm2: LayerNorm,
    dropout: f32,
}

impl EncoderLayer {
    fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        let d = cfg.d_model;
        Ok(Self {
            self_attn: Attention::new(cfg, vb.pp("self_attn"))?,
            linear1: Linear::new(d, cfg.ffn_dim, vb.pp("linear1"))?,
            linear2: Linear::new(cfg.ffn_dim, d, vb.pp("linear2"))?,
            norm1: LayerNorm::new(d, cfg.ln_eps, vb.pp("norm1"))?,
            norm2: LayerNorm::new(d, cfg.ln_eps, vb.pp("norm2"))?,
            dropout: cfg.dropout_encoder,
        })
    }

    fn forward(&self, x: &Tensor, mask: Option<&AttnMask>, mode: &mut Mode) -> Result<Tensor> {
        let attn = self.self_attn.forward(x, mask, mode)?;
        self.finish(x, &attn, mode)
    }

    /// Everything after attention: residual + norm1, FFN, residual + norm2.
    fn finish(&self, x: &Tensor, attn: &Tensor, mode: &mut Mode) -> Result<Tensor> {
        let residual = (x + mode.dropout(attn, self.dropout)?)?;
        let x = self.norm1.forward(&residual, mode)?;
        let h = mode.relu_dropout(&self.linear1.forward(&x, mode)?, self.dropout)?;
        let h = self.linear2.forward(&h, mode)?;
        self.norm2.forward(&(&x + mode.dropout(&h, self.dropout)?)?, mode)
    }
}

/// BatchNorm in eval mode with identity running statistics: a per-channel scale and shift.
#[derive(Debug, Clone)]
struct ChannelAffine {
    weight: Tensor,
    bias: Tensor,
}

impl ChannelAffine {
    fn new(dim: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            weight: vb.get_with_hints(dim, "weight", candle_nn::Init::Const(1.0))?,
            bias: vb.get_with_hints(dim, "bias", candle_nn::Init::Const(0.0))?,
        })
    }

    /// relu(x * weight + bias), the BN + ReLU after each of `FeatureFlat`'s convolutions.
    fn forward_relu(&self, x: &Tensor, mode: &Mode) -> Result<Tensor> {
        crate::nn::affine_relu(x, &self.weight, &self.bias, mode.is_train())
    }
}

/// E.T.'s `FeatureFlat` (enc_visual.py): 1x1 conv + BN + ReLU twice, flatten, linear to d_model.
#[derive(Debug, Clone)]
struct FeatureFlat {
    conv1: Linear,
    bn1: ChannelAffine,
    conv2: Linear,
    bn2: ChannelAffine,
    fc: Linear,
}

impl FeatureFlat {
    fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        let [h1, h2] = cfg.flat_hidden;
        Ok(Self {
            conv1: Linear::new(cfg.vis_channels, h1, vb.pp("conv1"))?,
            bn1: ChannelAffine::new(h1, vb.pp("bn1"))?,
            conv2: Linear::new(h1, h2, vb.pp("conv2"))?,
            bn2: ChannelAffine::new(h2, vb.pp("bn2"))?,
            fc: Linear::new(h2 * cfg.vis_cells, cfg.d_model, vb.pp("fc"))?,
        })
    }

    /// (N, cells, channels) -> (N, d_model).
    fn forward(&self, x: &Tensor, mode: &Mode) -> Result<Tensor> {
        let n = x.dim(0)?;
        let h = self.bn1.forward_relu(&self.conv1.forward(x, mode)?, mode)?;
        let h = self.bn2.forward_relu(&self.conv2.forward(&h, mode)?, mode)?;
        self.fc.forward(&h.reshape((n, ()))?, mode)
    }
}

/// `EncoderLang` (enc_lang.py): word embedding + sinusoidal PE, dropout, LayerNorm, transformer layers.
#[derive(Debug, Clone)]
struct LangEncoder {
    emb_word: Embedding,
    norm: LayerNorm,
    layers: Vec<EncoderLayer>,
    dropout: f32,
}

impl LangEncoder {
    fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            emb_word: embedding(cfg.word_vocab, cfg.d_model, vb.pp("emb_word"))?,
            norm: LayerNorm::new(cfg.d_model, cfg.ln_eps, vb.pp("norm"))?,
            layers: (0..cfg.lang_layers)
                .map(|i| EncoderLayer::new(cfg, vb.pp("layers").pp(i)))
                .collect::<Result<_>>()?,
            dropout: cfg.dropout_lang,
        })
    }

    /// ids (B, L) -> (B, L, D); `pad_mask` blocks padded words.
    fn forward(&self, ids: &Tensor, pe: &Tensor, pad_mask: Option<&AttnMask>, mode: &mut Mode) -> Result<Tensor> {
        let l = ids.dim(1)?;
        let x = self.emb_word.forward(ids)?.broadcast_add(&pe.narrow(0, 0, l)?)?;
        let mut x = self.norm.forward(&mode.dropout(&x, self.dropout)?, mode)?;
        for layer in &self.layers {
            x = layer.forward(&x, pad_mask, mode)?;
        }
        Ok(x)
    }
}

/// A padded training batch. `frames` holds backbone features, `actions` the expert actions (inputs and
/// targets: the mask hides action t from frame t).
#[derive(Debug, Clone)]
pub struct Batch {
    /// (B, Lmax) u32 word ids.
    pub lang: Tensor,
    pub lang_lens: Vec<usize>,
    /// (B, Tmax, cells, channels) f32.
    pub frames: Tensor,
    /// (B, Tmax) u32 action ids.
    pub actions: Tensor,
    pub frame_lens: Vec<usize>,
}

/// Head outputs on frame tokens: logits for actions and objects, sigmoid progress and subgoal.
#[derive(Debug, Clone)]
pub struct Outputs {
    /// (B, T, n_actions)
    pub action: Tensor,
    /// (B, T, n_object_classes)
    pub object: Tensor,
    /// (B, T)
    pub progress: Tensor,
    /// (B, T)
    pub subgoal: Tensor,
    /// (B, T, D): the object head's input (frame-token output + object skip), for auxiliary losses.
    pub object_input: Tensor,
}

/// Head outputs for one step of one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct StepOutput {
    pub action: Vec<f32>,
    pub object: Vec<f32>,
    pub progress: f32,
    pub subgoal: f32,
}

/// Per-layer keys and values of one episode so far.
#[derive(Debug, Clone)]
struct LayerCache {
    /// (1, H, L + t, dh): language then frames 0..t-1 (detached: no step's graph outlives it).
    k: Tensor,
    v: Tensor,
    /// The latest action's (k, v): the only action a new token attends to.
    action: Option<(Tensor, Tensor)>,
}

impl LayerCache {
    /// Attention of an episode's new tokens (q, k, v: (1, H, n, dh); n = 2 is action t-1 then frame t, n = 1
    /// frame 0) over this layer's cache, which takes them in; -> unprojected heads (1, n, D).
    fn attend_new(&mut self, attn: &Attention, q: &Tensor, k: &Tensor, v: &Tensor) -> Result<Tensor> {
        let n = q.dim(2)?;
        let new = |x: &Tensor, i: usize| x.narrow(2, i, 1);
        let (qf, kf, vf) = (new(q, n - 1)?, new(k, n - 1)?, new(v, n - 1)?);
        let mut outs = vec![];
        let frames_k = Tensor::cat(&[&self.k, &kf], 2)?;
        let frames_v = Tensor::cat(&[&self.v, &vf], 2)?;
        if n == 2 {
            // Action t-1 sees language, frames 0..=t-1 and action t-2; frame t additionally sees
            // itself and action t-1.
            let (qa, ka, va) = (new(q, 0)?, new(k, 0)?, new(v, 0)?);
            let (keys, values) = match &self.action {
                Some((pk, pv)) => (Tensor::cat(&[&self.k, pk], 2)?, Tensor::cat(&[&self.v, pv], 2)?),
                None => (self.k.clone(), self.v.clone()),
            };
            outs.push(attn.attend(&qa, &keys, &values)?);
            let keys = Tensor::cat(&[&frames_k, &ka], 2)?;
            let values = Tensor::cat(&[&frames_v, &va], 2)?;
            outs.push(attn.attend(&qf, &keys, &values)?);
            self.action = Some((ka, va));
        } else {
            outs.push(attn.attend(&qf, &frames_k, &frames_v)?);
        }
        self.k = frames_k;
        self.v = frames_v;
        Tensor::cat(&outs, 1)
    }
}

/// The incremental state of one episode: language encoded once, K/V per multimodal layer.
#[derive(Debug, Clone)]
pub struct EpisodeCache {
    layers: Vec<LayerCache>,
    lang_len: usize,
    t: usize,
}

impl EpisodeCache {
    /// Frames consumed so far.
    pub fn steps(&self) -> usize {
        self.t
    }
}

#[derive(Debug, Clone)]
pub struct EpisodicTransformer {
    cfg: Config,
    lang: LangEncoder,
    vis_feat: FeatureFlat,
    object_feat: FeatureFlat,
    emb_action: Embedding,
    enc_norm: LayerNorm,
    enc_layers: Vec<EncoderLayer>,
    dec_action: Linear,
    dec_object: Linear,
    dec_progress: Linear,
    dec_subgoal: Linear,
    /// Sinusoidal table already divided by sqrt(d), long enough for both encodings.
    pe: Tensor,
}

impl EpisodicTransformer {
    pub fn new(cfg: &Config, vb: VarBuilder) -> Result<Self> {
        let d = cfg.d_model;
        if d % cfg.n_heads != 0 {
            candle_core::bail!("d_model {} is not divisible by n_heads {}", d, cfg.n_heads);
        }
        Ok(Self {
            cfg: cfg.clone(),
            lang: LangEncoder::new(cfg, vb.pp("lang"))?,
            vis_feat: FeatureFlat::new(cfg, vb.pp("vis_feat"))?,
            object_feat: FeatureFlat::new(cfg, vb.pp("object_feat"))?,
            emb_action: embedding(cfg.n_actions, d, vb.pp("emb_action"))?,
            enc_norm: LayerNorm::new(d, cfg.ln_eps, vb.pp("enc").pp("norm"))?,
            enc_layers: (0..cfg.vl_layers)
                .map(|i| EncoderLayer::new(cfg, vb.pp("enc").pp("layers").pp(i)))
                .collect::<Result<_>>()?,
            dec_action: Linear::new(d, d, vb.pp("dec_action"))?,
            dec_object: Linear::new(d, cfg.n_object_classes, vb.pp("dec_object"))?,
            dec_progress: Linear::new(d, 1, vb.pp("dec_progress"))?,
            dec_subgoal: Linear::new(d, 1, vb.pp("dec_subgoal"))?,
            pe: sinusoid_table(cfg.max_lang_pos.max(cfg.max_pos), d)?,
        })
    }

    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// Heads on frame-token outputs (B, T, D) and the object skip embedding (B, T, D).
    fn heads(&self, vis_out: &Tensor, obj_skip: &Tensor, mode: &Mode) -> Result<Outputs> {
        let (b, t, d) = vis_out.dims3()?;
        let action = self.dec_action.forward(vis_out, mode)?.reshape((b * t, d))?;
        let action = action.matmul(&self.emb_action.embeddings().t()?)?.reshape((b, t, ()))?;
        let object_input = (vis_out + obj_skip)?;
        let object = self.dec_object.forward(&object_input, mode)?;
        let progress = candle_nn::ops::sigmoid(&self.dec_progress.forward(vis_out, mode)?)?.squeeze(D::Minus1)?;
        let subgoal = candle_nn::ops::sigmoid(&self.dec_subgoal.forward(vis_out, mode)?)?.squeeze(D::Minus1)?;
        Ok(Outputs { action, object, progress, subgoal, object_input })
    }

    /// Frame embeddings for the encoder and the object-head skip: (N, cells, C) -> 2 x (N, D).
    fn embed_frames(&self, frames: &Tensor, mode: &mut Mode) -> Result<(Tensor, Tensor)> {
        let frames = mode.dropout(frames, self.cfg.dropout_vis)?;
        Ok((self.vis_feat.forward(&frames, mode)?, self.object_feat.forward(&frames, mode)?))
    }

    fn check_positions(&self, lang_len: usize, frames: usize) -> Result<()> {
        if lang_len > self.cfg.max_lang_pos || lang_len + frames > self.cfg.max_pos {
            candle_core::bail!(
                "sequence too long for the positional tables: {lang_len} words + {frames} steps (max_pos {})",
                self.cfg.max_pos
            );
        }
        Ok(())
    }

    /// Full-sequence forward (training, and the reference for the cache).
    pub fn forward(&self, batch: &Batch, mode: &mut Mode) -> Result<Outputs> {
        let (b, l_max) = batch.lang.dims2()?;
        let (_, t_max, cells, channels) = batch.frames.dims4()?;
        let d = self.cfg.d_model;
        for i in 0..b {
            self.check_positions(batch.lang_lens[i], t_max)?;
        }
        let dev = batch.frames.device();

        let lang_pad = lang_pad_mask(&batch.lang_lens, l_max);
        let lang = self.lang.forward(&batch.lang, &self.pe, Some(&lang_pad), mode)?;

        let flat = batch.frames.reshape((b * t_max, cells, channels))?;
        let (frames, obj_skip) = self.embed_frames(&flat, mode)?;
        let frames = frames.reshape((b, t_max, d))?;
        let obj_skip = obj_skip.reshape((b, t_max, d))?;
        let actions = self.emb_action.forward(&batch.actions)?;

        // Language positions 0..L, frame/action t at len_lang + t (unpadded length, per sample).
        let time_idx: Vec<u32> =
            (0..b).flat_map(|i| (0..t_max).map(move |t| (batch.lang_lens[i] + t) as u32)).collect();
        let time_pe = self.pe.index_select(&Tensor::from_vec(time_idx, b * t_max, dev)?, 0)?.reshape((b, t_max, d))?;
        let lang = lang.broadcast_add(&self.pe.narrow(0, 0, l_max)?)?;
        let x = Tensor::cat(&[lang, (frames + &time_pe)?, (actions + &time_pe)?], 1)?;
        let mut x = mode.dropout(&self.enc_norm.forward(&x, mode)?, self.cfg.dropout_emb)?;

        let mask = vl_mask(&batch.lang_lens, l_max, &batch.frame_lens, t_max);
        for layer in &self.enc_layers {
            x = layer.forward(&x, Some(&mask), mode)?;
        }
        self.heads(&x.narrow(1, l_max, t_max)?, &obj_skip, mode)
    }

    /// Encode an episode's instruction once; the returned cache is advanced by [`Self::step`].
    pub fn start_episode(&self, lang: &[u32]) -> Result<EpisodeCache> {
        self.check_positions(lang.len(), 0)?;
        let mode = &mut Mode::Eval;
        let ids = Tensor::new(lang, &Device::Cpu)?.unsqueeze(0)?;
        let x = self.lang.forward(&ids, &self.pe, None, mode)?;
        let mut x = self.enc_norm.forward(&x.broadcast_add(&self.pe.narrow(0, 0, lang.len())?)?, mode)?;
        let mut layers = Vec::with_capacity(self.enc_layers.len());
        for (i, layer) in self.enc_layers.iter().enumerate() {
            let (q, k, v) = layer.self_attn.qkv(&x)?;
            // The last layer's language outputs are never read.
            if i + 1 < self.enc_layers.len() {
                let attn = layer.self_attn.project(&layer.self_attn.attend(&q, &k, &v)?)?;
                x = layer.finish(&x, &attn, mode)?;
            }
            layers.push(LayerCache { k, v, action: None });
        }
        Ok(EpisodeCache { layers, lang_len: lang.len(), t: 0 })
    }

    /// Consume frame t (features `[cells, channels]`) and the action executed after frame t-1
    /// (`None` only at t = 0); return the heads' outputs on frame t.
    pub fn step(&self, cache: &mut EpisodeCache, frame: &Tensor, prev_action: Option<u32>) -> Result<StepOutput> {
        let mut out = self.step_batch(&mut [(cache, prev_action)], &frame.unsqueeze(0)?)?;
        Ok(out.remove(0))
    }

    /// Whether [`Self::step`] can take this episode's next frame: the positional tables are long enough
    /// and a previous action is given exactly when t > 0.
    pub fn check_step(&self, cache: &EpisodeCache, prev_action: Option<u32>) -> Result<()> {
        let t = cache.t;
        self.check_positions(cache.lang_len, t + 1)?;
        if (t == 0) != prev_action.is_none() {
            candle_core::bail!("step {t}: a previous action is required exactly when t > 0");
        }
        Ok(())
    }

    /// [`Self::step`] for B episodes at once: `frames` (B, cells, channels), one (cache, previous action)
    /// per episode. The frame embeddings, projections, feed-forward layers and heads run once on the B
    /// episodes' new tokens stacked (where batching saves time); attention runs per episode over its own
    /// cache, whose lengths differ. Each episode's outputs are bitwise those of `step` alone, whichever
    /// episodes share the batch (up to 64 of them; see [`tiled_rows`]).
    pub fn step_batch(&self, episodes: &mut [(&mut EpisodeCache, Option<u32>)], frames: &Tensor) -> Result<Vec<StepOutput>> {
        for (cache, prev) in episodes.iter() {
            self.check_step(cache, *prev)?;
        }
        let mode = &mut Mode::Eval;
        let b = episodes.len();
        let cfg = &self.cfg;
        let [h1, h2] = cfg.flat_hidden;
        let frame_rows_min = tiled_rows(cfg.d_model).max(tiled_rows(h1.min(h2)).div_ceil(cfg.vis_cells));
        let (frame_emb, obj_skip) = self.embed_frames(&pad_rows(frames, 0, frame_rows_min)?, mode)?;
        let (frame_emb, obj_skip) = (frame_emb.narrow(0, 0, b)?, obj_skip.narrow(0, 0, b)?);
        // Rows in episode order: its previous action (if any), then its frame, each at its time position.
        let (mut actions, mut rows, mut pos, mut frame_rows) = (vec![], vec![], vec![], vec![]);
        for (i, (cache, prev)) in episodes.iter().enumerate() {
            let p = (cache.lang_len + cache.t) as u32;
            if let Some(a) = prev {
                rows.push((b + actions.len()) as u32);
                actions.push(*a);
                pos.push(p - 1);
            }
            frame_rows.push(rows.len() as u32);
            rows.push(i as u32);
            pos.push(p);
        }
        let ids = |v: Vec<u32>| {
            let n = v.len();
            Tensor::from_vec(v, n, &Device::Cpu)
        };
        let emb = if actions.is_empty() {
            frame_emb
        } else {
            Tensor::cat(&[frame_emb, self.emb_action.forward(&ids(actions)?)?], 0)?
        };
        let tokens = (emb.index_select(&ids(rows)?, 0)? + self.pe.index_select(&ids(pos)?, 0)?)?;
        let token_rows = tiled_rows(cfg.d_model.min(cfg.ffn_dim));
        let mut x = self.enc_norm.forward(&pad_rows(&tokens, 0, token_rows)?.unsqueeze(0)?, mode)?;

        for (l, layer) in self.enc_layers.iter().enumerate() {
            let (q, k, v) = layer.self_attn.qkv(&x)?;
            let mut heads = Vec::with_capacity(b);
            let mut r = 0;
            for (cache, prev) in episodes.iter_mut() {
                let n = 1 + usize::from(prev.is_some());
                let part = |x: &Tensor| x.narrow(2, r, n);
                heads.push(cache.layers[l].attend_new(&layer.self_attn, &part(&q)?, &part(&k)?, &part(&v)?)?);
                r += n;
            }
            let heads = pad_rows(&Tensor::cat(&heads, 1)?, 1, token_rows)?;
            x = layer.finish(&x, &layer.self_attn.project(&heads)?, mode)?;
        }
        let head_rows = tiled_rows(cfg.d_model.min(cfg.n_object_classes).min(cfg.n_actions));
        let vis_out = x.squeeze(0)?.index_select(&ids(frame_rows)?, 0)?;
        let (vis_out, obj_skip) = (pad_rows(&vis_out, 0, head_rows)?, pad_rows(&obj_skip, 0, head_rows)?);
        let out = self.heads(&vis_out.unsqueeze(0)?, &obj_skip.unsqueeze(0)?, mode)?;
        let first = |x: &Tensor| x.squeeze(0)?.narrow(0, 0, b);
        let (action, object) = (first(&out.action)?.to_vec2::<f32>()?, first(&out.object)?.to_vec2::<f32>()?);
        let (progress, subgoal) = (first(&out.progress)?.to_vec1::<f32>()?, first(&out.subgoal)?.to_vec1::<f32>()?);
        for (cache, _) in episodes.iter_mut() {
            cache.t += 1;
        }
        let outputs = action.into_iter().zip(object).zip(progress.into_iter().zip(subgoal));
        Ok(outputs.map(|((action, object), (progress, subgoal))| StepOutput { action, object, progress, subgoal }).collect())
    }

    /// The released E.T.'s per-step inference: re-encode the whole prefix (frames 0..=t, actions
    /// 0..t-1 plus a `<<pad>>` placeholder at t) and read frame t.
    pub fn step_full(&self, lang: &[u32], frames: &Tensor, prev_actions: &[u32]) -> Result<StepOutput> {
        let t = prev_actions.len();
        let mut actions = prev_actions.to_vec();
        actions.push(0);
        let batch = Batch {
            lang: Tensor::new(lang, &Device::Cpu)?.unsqueeze(0)?,
            lang_lens: vec![lang.len()],
            frames: frames.narrow(0, 0, t + 1)?.unsqueeze(0)?,
            actions: Tensor::new(actions.as_slice(), &Device::Cpu)?.unsqueeze(0)?,
            frame_lens: vec![t + 1],
        };
        let out = self.forward(&batch, &mut Mode::Eval)?;
        let at = |x: &Tensor| -> Result<Vec<f32>> { x.get(0)?.get(t)?.flatten_all()?.to_vec1() };
        Ok(StepOutput {
            action: at(&out.action)?,
            object: at(&out.object)?,
            progress: at(&out.progress)?[0],
            subgoal: at(&out.subgoal)?[0],
        })
    }
}

/// gemm, under `Linear` and `matmul`, computes an (m x k) . (k x n) product with one of several kernels
/// chosen by shape (dot products while m = 1 or m·n <= 256, else a tiled kernel, whose blocking of k is also
/// fixed while m, n <= 64), and they round differently. A step padded to this many rows for its narrowest
/// product stays on the tiled kernel whatever the batch, so batching changes no episode's outputs.
fn tiled_rows(n: usize) -> usize {
    (256 / n + 1).max(2)
}

/// `x` with zero rows appended along `dim` up to `rows`.
fn pad_rows(x: &Tensor, dim: usize, rows: usize) -> Result<Tensor> {
    let n = x.dim(dim)?;
    if n >= rows {
        return Ok(x.clone());
    }
    let mut shape = x.dims().to_vec();
    shape[dim] = rows - n;
    Tensor::cat(&[x, &Tensor::zeros(shape, x.dtype(), x.device())?], dim)
}

/// (B, 1, L): 0 for words, BLOCKED for padding.
fn lang_pad_mask(lang_lens: &[usize], l_max: usize) -> AttnMask {
    let m: Vec<f32> =
        lang_lens.iter().flat_map(|&n| (0..l_max).map(move |j| if j < n { 0.0 } else { BLOCKED })).collect();
    AttnMask { values: m.into(), rows: 1, keys: l_max }
}

/// E.T.'s multimodal mask combined with key padding, (B, S, S) with S = Lmax + 2 Tmax
/// (model_util.py `generate_attention_mask` with num_input_actions = 1).
pub fn vl_mask(lang_lens: &[usize], l_max: usize, frame_lens: &[usize], t_max: usize) -> AttnMask {
    let s = l_max + 2 * t_max;
    let mut m = vec![BLOCKED; lang_lens.len() * s * s];
    // Token kind and time index of position p.
    let token = |p: usize| -> (u8, usize) {
        if p < l_max {
            (0, p)
        } else if p < l_max + t_max {
            (1, p - l_max)
        } else {
            (2, p - l_max - t_max)
        }
    };
    for (b, (&nl, &nt)) in lang_lens.iter().zip(frame_lens).enumerate() {
        for q in 0..s {
            let (kq, tq) = token(q);
            for k in 0..s {
                let (kk, tk) = token(k);
                let padded = if kk == 0 { tk >= nl } else { tk >= nt };
                let allowed = match (kq, kk) {
                    (_, 0) => true,
                    (0, _) => false,
                    (_, 1) => tk <= tq,
                    (_, _) => tk + 1 == tq,
                };
                if allowed && !padded {
                    m[(b * s + q) * s + k] = 0.0;
                }
            }
        }
    }
    AttnMask { values: m.into(), rows: s, keys: s }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::{init_seeded, var_builder};

    /// A cache lives for the whole episode: a tracked key or value would keep every earlier step's graph
    /// alive through it, so memory and backward work would grow with each closed-loop step.
    #[test]
    fn the_cache_holds_detached_tensors() {
        let cfg = Config { d_model: 16, n_heads: 2, ffn_dim: 16, vis_channels: 4, vis_cells: 4, flat_hidden: [4, 2], ..Config::cpu(10) };
        let vm = candle_nn::VarMap::new();
        let model = EpisodicTransformer::new(&cfg, var_builder(&vm)).unwrap();
        init_seeded(&vm, 0, Config::init_rule).unwrap();
        // The weights are variables: what the step computes from them through candle's own ops is tracked.
        assert!(model.emb_action.forward(&Tensor::new(&[4u32], &Device::Cpu).unwrap()).unwrap().track_op());
        let frame = Tensor::ones((cfg.vis_cells, cfg.vis_channels), candle_core::DType::F32, &Device::Cpu).unwrap();
        let mut cache = model.start_episode(&[1, 2, 3]).unwrap();
        for t in 0..6 {
            model.step(&mut cache, &frame, (t > 0).then_some(4)).unwrap();
        }
        for (i, lc) in cache.layers.iter().enumerate() {
            let (ka, va) = lc.action.as_ref().expect("an action is cached after step 1");
            for (name, x) in [("keys", &lc.k), ("values", &lc.v), ("action key", ka), ("action value", va)] {
                assert!(!x.track_op(), "layer {i}: cached {name} belong to an autograd graph");
            }
        }
    }
}
