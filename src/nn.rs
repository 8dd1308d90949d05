//! Differentiable building blocks and reproducibility helpers for training on candle's CPU backend.
//!
//! candle's fused `LayerNorm`, `RmsNorm` and `softmax_last_dim` have no backward pass, and its CPU RNG
//! cannot be seeded (see ../shared/reference/rust_stack.md §5). This module supplies what training needs
//! instead: a seeded [`Rng`], a [`Mode`] that carries it (train: dropout and recorded backward passes;
//! eval: neither), [`Linear`], [`LayerNorm`] and attention as fused kernels with their own backward
//! (`fused`), seeded variable init, and an [`AdamW`] whose moments can be checkpointed so that a resumed
//! run continues exactly.

use std::cell::RefCell;
use std::collections::HashMap;
use std::path::Path;

use candle_core::{backprop::GradStore, CpuStorage, DType, Device, Layout, Result, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use rayon::prelude::*;

mod fused;
pub use fused::{affine_relu, AttnMask};

/// Small deterministic generator (SplitMix64 seeding + xorshift64*): reproducible on every platform.
#[derive(Debug, Clone)]
pub struct Rng {
    state: u64,
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        // SplitMix64 scrambles the seed so nearby seeds give unrelated streams; xorshift state must be non-zero.
        let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        Self { state: z | 1 }
    }

    /// A generator for one named purpose, independent of the order in which purposes are drawn.
    pub fn derived(seed: u64, tag: &str) -> Self {
        // FNV-1a of the tag mixed into the seed.
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in tag.bytes() {
            h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
        Self::new(seed ^ h.rotate_left(17))
    }

    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.state;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.state = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Uniform integer in [0, n).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }

    pub fn shuffle<T>(&mut self, xs: &mut [T]) {
        for i in (1..xs.len()).rev() {
            xs.swap(i, self.below(i + 1));
        }
    }
}

/// Forward-pass mode. `Train` applies dropout from its generator and records the backward pass of the
/// fused ops; `Eval` is deterministic and records nothing.
pub enum Mode<'a> {
    Eval,
    Train(&'a mut Rng),
}

impl Mode<'_> {
    pub fn is_train(&self) -> bool {
        matches!(self, Mode::Train(_))
    }

    /// Inverted-dropout factors for `n` elements: 0 with probability `p`, else 1/(1-p); `None` in eval
    /// mode or for `p` = 0. Each draw of the generator decides four elements (16 bits each).
    pub fn dropout_factors(&mut self, n: usize, p: f32) -> Option<Vec<f32>> {
        let rng = match self {
            Mode::Train(rng) if p > 0.0 => rng,
            _ => return None,
        };
        let (scale, cut) = (1.0 / (1.0 - p), (p * 65536.0).round() as u64);
        let mut f = Vec::with_capacity(n + 3);
        while f.len() < n {
            let r = rng.next_u64();
            f.extend((0..4).map(|i| if (r >> (16 * i)) & 0xffff < cut { 0.0 } else { scale }));
        }
        f.truncate(n);
        Some(f)
    }

    /// Inverted dropout: zero with probability `p`, scale the rest by 1/(1-p).
    pub fn dropout(&mut self, x: &Tensor, p: f32) -> Result<Tensor> {
        match self.dropout_factors(x.elem_count(), p) {
            Some(f) => fused::scale_elements(x, f),
            None => Ok(x.clone()),
        }
    }

    /// relu(x) followed by dropout `p`, as one op in training.
    pub fn relu_dropout(&mut self, x: &Tensor, p: f32) -> Result<Tensor> {
        match self.dropout_factors(x.elem_count(), p) {
            Some(f) => fused::relu_scale_elements(x, f),
            None => x.relu(),
        }
    }

    /// Multi-head self-attention of the packed projections (B, S, 3D) -> (B, S, D), with dropout `p` on
    /// the attention probabilities.
    pub fn attention(&mut self, qkv: &Tensor, heads: usize, mask: Option<AttnMask>, p: f32) -> Result<Tensor> {
        let (b, s, _) = qkv.dims3()?;
        let dropout = self.dropout_factors(b * heads * s * s, p);
        fused::attention(qkv, heads, mask, dropout, self.is_train())
    }
}

/// `torch.nn.Linear`: y = x W^T + b over the last dimension, parameters `weight` (out, in) and `bias`.
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Tensor,
}

impl Linear {
    pub fn new(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Self> {
        let bound = 1.0 / (in_dim as f64).sqrt();
        let init = candle_nn::Init::Uniform { lo: -bound, up: bound };
        Ok(Self { weight: vb.get_with_hints((out_dim, in_dim), "weight", init)?, bias: vb.get_with_hints(out_dim, "bias", init)? })
    }

    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    pub fn forward(&self, x: &Tensor, mode: &Mode) -> Result<Tensor> {
        fused::linear(x, &self.weight, &self.bias, mode.is_train())
    }
}

/// LayerNorm over the last dimension with PyTorch's parameter names (`weight`, `bias`).
#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f32,
}

impl LayerNorm {
    pub fn new(dim: usize, eps: f32, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get_with_hints(dim, "weight", candle_nn::Init::Const(1.0))?;
        let bias = vb.get_with_hints(dim, "bias", candle_nn::Init::Const(0.0))?;
        Ok(Self { weight, bias, eps })
    }

    pub fn forward(&self, x: &Tensor, mode: &Mode) -> Result<Tensor> {
        fused::layer_norm(x, &self.weight, &self.bias, self.eps, mode.is_train())
    }
}

/// How one variable is initialised by [`init_seeded`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Init {
    Zeros,
    Ones,
    /// Uniform in [-bound, bound].
    Uniform(f32),
}

/// Overwrite every variable of `vm` deterministically. Each variable draws from its own generator
/// derived from `seed` and its name, so the result does not depend on HashMap or creation order.
pub fn init_seeded(vm: &VarMap, seed: u64, rule: impl Fn(&str, &[usize]) -> Init) -> Result<()> {
    let data = vm.data().lock().expect("VarMap lock poisoned");
    for (name, var) in data.iter() {
        let dims = var.dims().to_vec();
        let n: usize = dims.iter().product();
        let values = match rule(name, &dims) {
            Init::Zeros => vec![0f32; n],
            Init::Ones => vec![1f32; n],
            Init::Uniform(b) => {
                let mut rng = Rng::derived(seed, name);
                (0..n).map(|_| (rng.uniform() * 2.0 - 1.0) * b).collect()
            }
        };
        var.set(&Tensor::from_vec(values, dims, var.device())?.to_dtype(var.dtype())?)?;
    }
    Ok(())
}

/// Sorted (name, variable) pairs of a VarMap.
pub fn named_vars(vm: &VarMap) -> Vec<(String, Var)> {
    let data = vm.data().lock().expect("VarMap lock poisoned");
    let mut vars: Vec<(String, Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars
}

/// Number of scalar parameters in a VarMap.
pub fn param_count(vm: &VarMap) -> usize {
    named_vars(vm).iter().map(|(_, v)| v.elem_count()).sum()
}

/// Decoupled-weight-decay Adam (Loshchilov & Hutter; the same update as torch.optim.AdamW and
/// candle_nn::AdamW) with state that can be saved and restored for exact resumption. Each variable is
/// updated in one pass over its value, gradient and moments (f32 variables only).
pub struct AdamW {
    vars: Vec<Moments>,
    step_t: usize,
    pub lr: f64,
    pub weight_decay: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
}

/// One variable and its first and second moments.
struct Moments {
    name: String,
    var: Var,
    m: Vec<f32>,
    v: Vec<f32>,
}

impl AdamW {
    /// Optimise `vars` (e.g. [`named_vars`] of one or several VarMaps; names key the saved moments).
    pub fn new(vars: Vec<(String, Var)>, lr: f64, weight_decay: f64) -> Result<Self> {
        let vars = vars
            .into_iter()
            .map(|(name, var)| {
                if var.dtype() != DType::F32 {
                    candle_core::bail!("AdamW: {name} is {:?}, not f32", var.dtype());
                }
                let n = var.elem_count();
                Ok(Moments { name, var, m: vec![0.0; n], v: vec![0.0; n] })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { vars, step_t: 0, lr, weight_decay, beta1: 0.9, beta2: 0.999, eps: 1e-8 })
    }

    pub fn steps_done(&self) -> usize {
        self.step_t
    }

    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step_t += 1;
        let (b1, b2) = (self.beta1, self.beta2);
        let update = Update {
            scale_m: (1.0 / (1.0 - b1.powi(self.step_t as i32))) as f32,
            scale_v: (1.0 / (1.0 - b2.powi(self.step_t as i32))) as f32,
            b1: b1 as f32,
            b2: b2 as f32,
            eps: self.eps as f32,
            lr: self.lr as f32,
            decay: (1.0 - self.lr * self.weight_decay) as f32,
        };
        // Every element is updated on its own, so the variables (and chunks of each) can go in parallel.
        self.vars.par_iter_mut().try_for_each(|Moments { var, m, v, .. }| {
            let Some(g) = grads.get(var.as_tensor()) else { return Ok(()) };
            var.as_tensor().inplace_op2(&g.contiguous()?, &UpdateOp { update, moments: RefCell::new((m, v)) })
        })
    }

    /// Save moments and the step counter (safetensors).
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut map: HashMap<String, Tensor> = HashMap::new();
        for Moments { name, var, m, v } in &self.vars {
            map.insert(format!("m.{name}"), Tensor::from_slice(m, var.shape(), &Device::Cpu)?);
            map.insert(format!("v.{name}"), Tensor::from_slice(v, var.shape(), &Device::Cpu)?);
        }
        map.insert("step_t".into(), Tensor::new(&[self.step_t as u32], &Device::Cpu)?);
        candle_core::safetensors::save(&map, path)
    }

    pub fn load(&mut self, path: &Path) -> Result<()> {
        let map = candle_core::safetensors::load(path, &Device::Cpu)?;
        let get = |k: &str| {
            map.get(k).cloned().ok_or_else(|| candle_core::Error::Msg(format!("{}: missing tensor {k}", path.display())))
        };
        for Moments { name, var, m, v } in self.vars.iter_mut() {
            for (moment, key) in [(m, "m"), (v, "v")] {
                let t = get(&format!("{key}.{name}"))?;
                if t.shape() != var.shape() {
                    candle_core::bail!("{}: moment shape mismatch for {name}", path.display());
                }
                *moment = t.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?;
            }
        }
        self.step_t = get("step_t")?.to_vec1::<u32>()?[0] as usize;
        Ok(())
    }
}

/// AdamW's per-step constants.
#[derive(Clone, Copy)]
struct Update {
    scale_m: f32,
    scale_v: f32,
    b1: f32,
    b2: f32,
    eps: f32,
    lr: f32,
    decay: f32,
}

impl Update {
    fn apply(&self, w: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        let Self { scale_m, scale_v, b1, b2, eps, lr, decay } = *self;
        for (((w, g), m), v) in w.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *w = *w * decay - lr * (*m * scale_m) / ((*v * scale_v).sqrt() + eps);
        }
    }
}

/// One variable's AdamW update, in place on its storage (the gradient is the second operand).
struct UpdateOp<'a> {
    update: Update,
    moments: RefCell<(&'a mut Vec<f32>, &'a mut Vec<f32>)>,
}

impl candle_core::InplaceOp2 for UpdateOp<'_> {
    fn name(&self) -> &'static str {
        "etclip-adamw"
    }

    fn cpu_fwd(&self, w: &mut CpuStorage, wl: &Layout, g: &CpuStorage, gl: &Layout) -> Result<()> {
        let (CpuStorage::F32(w), Some((w0, w1)), Some((g0, g1))) = (w, wl.contiguous_offsets(), gl.contiguous_offsets()) else {
            candle_core::bail!("AdamW: a variable that is not contiguous f32, or a non-contiguous gradient")
        };
        let (w, g) = (&mut w[w0..w1], &g.as_slice::<f32>()?[g0..g1]);
        let (m, v) = &mut *self.moments.borrow_mut();
        if g.len() != w.len() || m.len() != w.len() {
            candle_core::bail!("AdamW: {} weights, {} gradients, {} moments", w.len(), g.len(), m.len());
        }
        const CHUNK: usize = 1 << 14;
        let update = self.update;
        w.par_chunks_mut(CHUNK)
            .zip(g.par_chunks(CHUNK))
            .zip(m.par_chunks_mut(CHUNK))
            .zip(v.par_chunks_mut(CHUNK))
            .for_each(|(((w, g), m), v)| update.apply(w, g, m, v));
        Ok(())
    }
}

/// An f32 CPU builder over a VarMap: blocks built through it create their variables in `vm`.
pub fn var_builder(vm: &VarMap) -> VarBuilder<'static> {
    VarBuilder::from_varmap(vm, DType::F32, &Device::Cpu)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rng_is_reproducible_and_uniform() {
        let a: Vec<u64> = { let mut r = Rng::new(7); (0..5).map(|_| r.next_u64()).collect() };
        let b: Vec<u64> = { let mut r = Rng::new(7); (0..5).map(|_| r.next_u64()).collect() };
        assert_eq!(a, b);
        let mut r = Rng::new(1);
        let mean: f32 = (0..10_000).map(|_| r.uniform()).sum::<f32>() / 10_000.0;
        assert!((mean - 0.5).abs() < 0.02, "{mean}");
    }

    #[test]
    fn layer_norm_train_mode_has_gradients_and_matches_eval() -> Result<()> {
        let vm = VarMap::new();
        let ln = LayerNorm::new(8, 1e-5, var_builder(&vm).pp("ln"))?;
        let x = Var::from_tensor(&Tensor::arange(0f32, 16.0, &Device::Cpu)?.reshape((2, 8))?)?;
        let mut rng = Rng::new(0);
        let y = ln.forward(x.as_tensor(), &Mode::Train(&mut rng))?;
        let y_eval = ln.forward(x.as_tensor(), &Mode::Eval)?;
        let diff = (&y - &y_eval)?.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(diff < 1e-5, "{diff}");
        let grads = (y.sqr()?.sum_all()? + y.sum_all()?)?.backward()?;
        assert!(grads.get(x.as_tensor()).is_some());
        for (name, var) in named_vars(&vm) {
            assert!(grads.get(var.as_tensor()).is_some(), "{name}");
        }
        Ok(())
    }

    #[test]
    fn adamw_matches_candle_nn_adamw() -> Result<()> {
        use candle_nn::Optimizer;
        let x = Tensor::arange(0f32, 8.0, &Device::Cpu)?.reshape((2, 4))?;
        let (ours, theirs) = (VarMap::new(), VarMap::new());
        let w = var_builder(&ours).get_with_hints((4, 3), "w", candle_nn::Init::Const(0.5))?;
        let w2 = var_builder(&theirs).get_with_hints((4, 3), "w", candle_nn::Init::Const(0.5))?;
        let mut opt = AdamW::new(named_vars(&ours), 1e-2, 0.1)?;
        let params = candle_nn::ParamsAdamW { lr: 1e-2, weight_decay: 0.1, ..Default::default() };
        let mut reference = candle_nn::AdamW::new(theirs.all_vars(), params)?;
        for _ in 0..3 {
            opt.step(&x.matmul(&w)?.sqr()?.sum_all()?.backward()?)?;
            reference.backward_step(&x.matmul(&w2)?.sqr()?.sum_all()?)?;
        }
        let diff = (&w - &w2)?.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(diff < 1e-6, "{diff}");
        assert!(w.is_variable() && w.track_op());
        Ok(())
    }

    #[test]
    fn dropout_keeps_mean_and_eval_is_identity() -> Result<()> {
        let x = Tensor::ones(10_000, DType::F32, &Device::Cpu)?;
        let mut rng = Rng::new(3);
        let y = Mode::Train(&mut rng).dropout(&x, 0.5)?;
        let mean = y.mean_all()?.to_scalar::<f32>()?;
        assert!((mean - 1.0).abs() < 0.05, "{mean}");
        let z = Mode::Eval.dropout(&x, 0.5)?;
        assert_eq!(z.to_vec1::<f32>()?, x.to_vec1::<f32>()?);
        Ok(())
    }
}
