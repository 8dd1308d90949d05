//! Fused CPU kernels with hand-written backward passes, for the layers a training step spends its time in.
//!
//! candle's autograd builds a node per elementwise op and, in backward, allocates a zeroed gradient per
//! node input; its `Linear` multiplies a 3-d input by a broadcast weight, whose gradient is then summed over
//! the batch with a strided reduction. These ops do one pass each way instead, and skip the gradient of an
//! input that tracks nothing (backbone features). Every sum runs in a fixed order, whatever the thread
//! count, so training stays reproducible per seed.

use std::sync::Mutex;

use candle_core::{bail, CpuStorage, CustomOp1, CustomOp3, Device, Layout, Result, Shape, Storage, Tensor};
use gemm::Parallelism;
use rayon::prelude::*;

/// Threads for one large matrix product (candle's own rule: `RAYON_NUM_THREADS`, else all cores).
fn parallelism() -> Parallelism {
    match candle_core::utils::get_num_threads() {
        n if n > 1 => Parallelism::Rayon(n),
        _ => Parallelism::None,
    }
}

/// Whether a kernel may split its work over rayon's threads.
fn threaded() -> bool {
    candle_core::utils::get_num_threads() > 1
}

/// Run `f(first_row, block)` on `out` cut into blocks of whole rows of width `d` (about 16K elements each), in
/// parallel when several threads are allowed.
fn rows_mut(out: &mut [f32], d: usize, f: impl Fn(usize, &mut [f32]) + Sync + Send) {
    if out.is_empty() || d == 0 {
        return;
    }
    let rows = ((1 << 14) / d).max(1);
    if threaded() {
        out.par_chunks_mut(rows * d).enumerate().for_each(|(i, block)| f(i * rows, block));
    } else {
        out.chunks_mut(rows * d).enumerate().for_each(|(i, block)| f(i * rows, block));
    }
}

/// `f` of each row of `x` (width `d`), in order, in parallel when several threads are allowed.
fn map_rows<T: Send>(x: &[f32], d: usize, f: impl Fn(&[f32]) -> T + Sync + Send) -> Vec<T> {
    if threaded() {
        x.par_chunks_exact(d).map(f).collect()
    } else {
        x.chunks_exact(d).map(f).collect()
    }
}

/// N per-column sums over all rows, `cols` long each: `f(columns)` returns the sums for one block of
/// columns. Blocks run in parallel when several threads are allowed; each column still adds its rows in
/// order, so the sums are the same whatever the thread count.
fn column_blocks<const N: usize>(
    cols: usize,
    f: impl Fn(std::ops::Range<usize>) -> [Vec<f32>; N] + Sync + Send,
) -> [Vec<f32>; N] {
    let threads = candle_core::utils::get_num_threads();
    let width = if threads > 1 { cols.div_ceil(4 * threads).next_multiple_of(16) } else { cols.max(1) };
    let blocks: Vec<_> = (0..cols).step_by(width).map(|c| c..(c + width).min(cols)).collect();
    let parts: Vec<[Vec<f32>; N]> =
        if threads > 1 { blocks.into_par_iter().map(&f).collect() } else { blocks.into_iter().map(&f).collect() };
    std::array::from_fn(|i| parts.iter().flat_map(|p| p[i].iter().copied()).collect())
}

/// `a[i] * b[i]` for every element, in parallel when several threads are allowed.
fn products(a: &[f32], b: &[f32]) -> Vec<f32> {
    let mut out = vec![0f32; a.len()];
    rows_mut(&mut out, 1, |i, block| block.iter_mut().zip(&a[i..]).zip(&b[i..]).for_each(|((o, a), b)| *o = a * b));
    out
}

/// A row-major view: `data[r * rs + c * cs]` is element (r, c).
#[derive(Clone, Copy)]
struct Mat<'a> {
    data: &'a [f32],
    rs: usize,
    cs: usize,
}

impl<'a> Mat<'a> {
    fn new(data: &'a [f32], rs: usize, cs: usize) -> Self {
        Self { data, rs, cs }
    }

    fn t(self) -> Self {
        Self { data: self.data, rs: self.cs, cs: self.rs }
    }

    fn fits(&self, rows: usize, cols: usize) -> bool {
        rows == 0 || cols == 0 || (rows - 1) * self.rs + (cols - 1) * self.cs < self.data.len()
    }
}

/// dst (m x n, row stride `dst_rs`) = `keep` * dst + `scale` * a (m x k) . b (k x n), where `keep` is 0 or 1.
#[allow(clippy::too_many_arguments)]
fn gemm(dst: &mut [f32], dst_rs: usize, accumulate: bool, a: Mat, b: Mat, (m, n, k): (usize, usize, usize), scale: f32, par: Parallelism) {
    assert!(a.fits(m, k) && b.fits(k, n) && Mat::new(dst, dst_rs, 1).fits(m, n), "gemm operand out of bounds");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            for r in 0..m {
                dst[r * dst_rs..r * dst_rs + n].fill(0.0);
            }
        }
        return;
    }
    // SAFETY: the bounds of every operand were checked above and `dst` is borrowed mutably.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            dst_rs as isize,
            accumulate,
            a.data.as_ptr(),
            a.cs as isize,
            a.rs as isize,
            b.data.as_ptr(),
            b.cs as isize,
            b.rs as isize,
            1.0,
            scale,
            false,
            false,
            false,
            par,
        )
    }
}

/// a (m x k) . b (k x n) * `scale` as a new row-major buffer (never zero-filled first: gemm writes it all).
fn product(a: Mat, b: Mat, (m, n, k): (usize, usize, usize), scale: f32, par: Parallelism) -> Vec<f32> {
    if k == 0 {
        return vec![0.0; m * n];
    }
    let mut dst = Vec::with_capacity(m * n);
    // SAFETY: with k > 0 and `accumulate` false, gemm writes every element of the m x n destination before
    // anything reads it; f32 has no invalid bit patterns.
    unsafe { dst.set_len(m * n) };
    gemm(&mut dst, n, false, a, b, (m, n, k), scale, par);
    dst
}

/// The contiguous f32 data of a storage.
fn slice<'a>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&s.as_slice::<f32>()?[a..b]),
        None => bail!("fused op: input is not contiguous"),
    }
}

/// Run `f` on the contiguous f32 data of a tensor.
fn read<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> Result<R>) -> Result<R> {
    let t = t.contiguous()?;
    let (s, l) = t.storage_and_layout();
    match &*s {
        Storage::Cpu(cs) => f(slice(cs, l)?),
        _ => bail!("fused op: CPU tensors only"),
    }
}

fn tensor(v: Vec<f32>, shape: impl Into<Shape>) -> Result<Tensor> {
    Tensor::from_vec(v, shape, &Device::Cpu)
}

/// `grad` as the gradient of `t`, or none where `t` tracks nothing.
fn grad_if_tracked(t: &Tensor, grad: Vec<f32>) -> Result<Option<Tensor>> {
    if t.track_op() { tensor(grad, t.shape()).map(Some) } else { Ok(None) }
}

/// Sum of the rows of an (n, cols) matrix.
fn column_sums(g: &[f32], cols: usize) -> Vec<f32> {
    let [s] = column_blocks(cols, |c| {
        let mut s = vec![0f32; c.len()];
        for row in g.chunks_exact(cols) {
            s.iter_mut().zip(&row[c.clone()]).for_each(|(a, b)| *a += b);
        }
        [s]
    });
    s
}

/// y = x W^T + b over the last dimension of x, for any number of leading dimensions.
struct LinearOp;

impl CustomOp3 for LinearOp {
    fn name(&self) -> &'static str {
        "etclip-linear"
    }

    fn cpu_fwd(&self, x: &CpuStorage, xl: &Layout, w: &CpuStorage, wl: &Layout, b: &CpuStorage, bl: &Layout) -> Result<(CpuStorage, Shape)> {
        let (x, w, b) = (slice(x, xl)?, slice(w, wl)?, slice(b, bl)?);
        let (out, inp) = wl.shape().dims2()?;
        if xl.dims().last() != Some(&inp) || b.len() != out {
            bail!("linear: input {:?}, weight {:?}, bias {:?}", xl.dims(), wl.dims(), bl.dims());
        }
        let rows = x.len() / inp;
        let mut y = vec![0f32; rows * out];
        rows_mut(&mut y, out, |_, block| block.chunks_exact_mut(out).for_each(|r| r.copy_from_slice(b)));
        gemm(&mut y, out, true, Mat::new(x, inp, 1), Mat::new(w, inp, 1).t(), (rows, out, inp), 1.0, parallelism());
        let mut dims = xl.dims().to_vec();
        *dims.last_mut().expect("rank >= 1") = out;
        Ok((CpuStorage::F32(y), dims.into()))
    }

    fn bwd(&self, x: &Tensor, w: &Tensor, b: &Tensor, _y: &Tensor, g: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (out, inp) = w.dims2()?;
        let rows = x.elem_count() / inp;
        read(g, |g| {
            let gx = if x.track_op() {
                read(w, |w| {
                    let gx = product(Mat::new(g, out, 1), Mat::new(w, inp, 1), (rows, inp, out), 1.0, parallelism());
                    tensor(gx, x.shape()).map(Some)
                })?
            } else {
                None
            };
            let gw = if w.track_op() {
                read(x, |x| {
                    let gw = product(Mat::new(g, out, 1).t(), Mat::new(x, inp, 1), (out, inp, rows), 1.0, parallelism());
                    tensor(gw, (out, inp)).map(Some)
                })?
            } else {
                None
            };
            let gb = if b.track_op() { Some(tensor(column_sums(g, out), out)?) } else { None };
            Ok((gx, gw, gb))
        })
    }
}

/// `x W^T + b` over the last dimension (PyTorch's `nn.Linear`); `train` records the backward pass.
pub fn linear(x: &Tensor, w: &Tensor, b: &Tensor, train: bool) -> Result<Tensor> {
    let x = x.contiguous()?;
    if train {
        x.apply_op3(w, b, LinearOp)
    } else {
        x.apply_op3_no_bwd(w, b, &LinearOp)
    }
}

/// LayerNorm over the last dimension (biased variance, as PyTorch).
struct LayerNormOp {
    eps: f32,
}

/// Mean and 1/std of one row.
fn row_stats(row: &[f32], eps: f32) -> (f32, f32) {
    let n = row.len() as f32;
    let mean = row.iter().sum::<f32>() / n;
    let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    (mean, 1.0 / (var + eps).sqrt())
}

impl CustomOp3 for LayerNormOp {
    fn name(&self) -> &'static str {
        "etclip-layer-norm"
    }

    fn cpu_fwd(&self, x: &CpuStorage, xl: &Layout, w: &CpuStorage, wl: &Layout, b: &CpuStorage, bl: &Layout) -> Result<(CpuStorage, Shape)> {
        let (x, w, b) = (slice(x, xl)?, slice(w, wl)?, slice(b, bl)?);
        let d = w.len();
        let mut y = vec![0f32; x.len()];
        rows_mut(&mut y, d, |r0, block| {
            for (xr, yr) in x[r0 * d..].chunks_exact(d).zip(block.chunks_exact_mut(d)) {
                let (mean, rstd) = row_stats(xr, self.eps);
                for (((y, x), w), b) in yr.iter_mut().zip(xr).zip(w).zip(b) {
                    *y = (x - mean) * rstd * w + b;
                }
            }
        });
        Ok((CpuStorage::F32(y), xl.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, w: &Tensor, b: &Tensor, _y: &Tensor, g: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let d = w.elem_count();
        let mut gx = vec![0f32; x.elem_count()];
        let [gw, gb] = read(x, |xs| {
            read(w, |ws| {
                read(g, |gs| {
                    let stats = map_rows(xs, d, |xr| row_stats(xr, self.eps));
                    rows_mut(&mut gx, d, |r0, block| {
                        let rows = xs[r0 * d..].chunks_exact(d).zip(gs[r0 * d..].chunks_exact(d)).zip(&stats[r0..]);
                        for (((xr, gr), &(mean, rstd)), gxr) in rows.zip(block.chunks_exact_mut(d)) {
                            let (mut sum_gw, mut sum_gwx) = (0f32, 0f32);
                            for ((x, g), w) in xr.iter().zip(gr).zip(ws) {
                                let gwi = g * w;
                                sum_gw += gwi;
                                sum_gwx += gwi * ((x - mean) * rstd);
                            }
                            let (m1, m2) = (sum_gw / d as f32, sum_gwx / d as f32);
                            for (((gx, x), g), w) in gxr.iter_mut().zip(xr).zip(gr).zip(ws) {
                                *gx = rstd * (g * w - m1 - ((x - mean) * rstd) * m2);
                            }
                        }
                    });
                    Ok(column_blocks(d, |c| {
                        let (mut gw, mut gb) = (vec![0f32; c.len()], vec![0f32; c.len()]);
                        for ((xr, gr), &(mean, rstd)) in xs.chunks_exact(d).zip(gs.chunks_exact(d)).zip(&stats) {
                            for (((gw, gb), x), g) in gw.iter_mut().zip(gb.iter_mut()).zip(&xr[c.clone()]).zip(&gr[c.clone()]) {
                                *gw += g * ((x - mean) * rstd);
                                *gb += g;
                            }
                        }
                        [gw, gb]
                    }))
                })
            })
        })?;
        Ok((grad_if_tracked(x, gx)?, grad_if_tracked(w, gw)?, grad_if_tracked(b, gb)?))
    }
}

pub fn layer_norm(x: &Tensor, w: &Tensor, b: &Tensor, eps: f32, train: bool) -> Result<Tensor> {
    let x = x.contiguous()?;
    if train {
        x.apply_op3(w, b, LayerNormOp { eps })
    } else {
        x.apply_op3_no_bwd(w, b, &LayerNormOp { eps })
    }
}

/// relu(x * w + b) with per-channel w and b over the last dimension (BatchNorm in eval mode, then ReLU).
struct AffineReluOp;

impl CustomOp3 for AffineReluOp {
    fn name(&self) -> &'static str {
        "etclip-affine-relu"
    }

    fn cpu_fwd(&self, x: &CpuStorage, xl: &Layout, w: &CpuStorage, wl: &Layout, b: &CpuStorage, bl: &Layout) -> Result<(CpuStorage, Shape)> {
        let (x, w, b) = (slice(x, xl)?, slice(w, wl)?, slice(b, bl)?);
        let d = w.len();
        let mut y = vec![0f32; x.len()];
        rows_mut(&mut y, d, |r0, block| {
            for (yr, xr) in block.chunks_exact_mut(d).zip(x[r0 * d..].chunks_exact(d)) {
                yr.iter_mut().zip(xr).zip(w).zip(b).for_each(|(((y, x), w), b)| *y = (x * w + b).max(0.0));
            }
        });
        Ok((CpuStorage::F32(y), xl.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, w: &Tensor, b: &Tensor, y: &Tensor, g: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let d = w.elem_count();
        let mut gx = vec![0f32; x.elem_count()];
        // ReLU passes the gradient where its output is positive
        let relu = |y: f32, g: f32| if y > 0.0 { g } else { 0.0 };
        let [gw, gb] = read(x, |xs| {
            read(w, |ws| {
                read(y, |ys| {
                    read(g, |gs| {
                        rows_mut(&mut gx, d, |r0, block| {
                            let rows = ys[r0 * d..].chunks_exact(d).zip(gs[r0 * d..].chunks_exact(d));
                            for (gxr, (yr, gr)) in block.chunks_exact_mut(d).zip(rows) {
                                gxr.iter_mut().zip(yr).zip(gr).zip(ws).for_each(|(((gx, &y), &g), w)| *gx = relu(y, g) * w);
                            }
                        });
                        Ok(column_blocks(d, |c| {
                            let (mut gw, mut gb) = (vec![0f32; c.len()], vec![0f32; c.len()]);
                            for ((xr, yr), gr) in xs.chunks_exact(d).zip(ys.chunks_exact(d)).zip(gs.chunks_exact(d)) {
                                let row = gw.iter_mut().zip(gb.iter_mut()).zip(&xr[c.clone()]).zip(&yr[c.clone()]).zip(&gr[c.clone()]);
                                for ((((gw, gb), x), &y), &g) in row {
                                    let gi = relu(y, g);
                                    *gw += gi * x;
                                    *gb += gi;
                                }
                            }
                            [gw, gb]
                        }))
                    })
                })
            })
        })?;
        Ok((grad_if_tracked(x, gx)?, grad_if_tracked(w, gw)?, grad_if_tracked(b, gb)?))
    }
}

/// relu(x * w + b) with per-channel `w`, `b` over the last dimension.
pub fn affine_relu(x: &Tensor, w: &Tensor, b: &Tensor, train: bool) -> Result<Tensor> {
    let x = x.contiguous()?;
    if train {
        x.apply_op3(w, b, AffineReluOp)
    } else {
        x.apply_op3_no_bwd(w, b, &AffineReluOp)
    }
}

/// Multiplication by a fixed factor per element (a dropout mask already scaled by 1/(1-p)).
struct ScaleOp {
    factors: Vec<f32>,
}

impl CustomOp1 for ScaleOp {
    fn name(&self) -> &'static str {
        "etclip-dropout"
    }

    fn cpu_fwd(&self, x: &CpuStorage, xl: &Layout) -> Result<(CpuStorage, Shape)> {
        Ok((CpuStorage::F32(products(slice(x, xl)?, &self.factors)), xl.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, _y: &Tensor, g: &Tensor) -> Result<Option<Tensor>> {
        read(g, |g| tensor(products(g, &self.factors), x.shape()).map(Some))
    }
}

/// x * factors elementwise (`factors` has x's element count).
pub fn scale_elements(x: &Tensor, factors: Vec<f32>) -> Result<Tensor> {
    if factors.len() != x.elem_count() {
        bail!("dropout: {} factors for {} elements", factors.len(), x.elem_count());
    }
    let x = x.contiguous()?;
    if x.track_op() {
        x.apply_op1(ScaleOp { factors })
    } else {
        x.apply_op1_no_bwd(&ScaleOp { factors })
    }
}

/// relu(x) * factors in one op: the factors become 0 wherever x <= 0, so the backward is the same product.
pub fn relu_scale_elements(x: &Tensor, mut factors: Vec<f32>) -> Result<Tensor> {
    read(x, |xs| {
        if xs.len() == factors.len() {
            rows_mut(&mut factors, 1, |i, block| {
                block.iter_mut().zip(&xs[i..]).filter(|(_, &v)| v <= 0.0).for_each(|(f, _)| *f = 0.0)
            });
        }
        Ok(())
    })?;
    scale_elements(x, factors)
}

/// Additive attention mask per sample: `(B, rows, keys)` with rows 1 (key padding) or the query count.
#[derive(Debug, Clone)]
pub struct AttnMask {
    pub values: std::sync::Arc<[f32]>,
    pub rows: usize,
    pub keys: usize,
}

/// Scaled dot-product self-attention of all heads, from the packed `in_proj` output (B, S, 3D) to the
/// merged heads (B, S, D): scores = q k^T / sqrt(dh) + mask, softmax, dropout, times v.
struct AttentionOp {
    heads: usize,
    mask: Option<AttnMask>,
    /// Dropout factors on the probabilities, (B, H, S, S).
    dropout: Option<Vec<f32>>,
    /// Softmax probabilities (S x S per sample and head) saved by a training forward for the backward pass.
    probs: Option<Mutex<Vec<Vec<f32>>>>,
}

/// Shapes of one attention call.
#[derive(Clone, Copy)]
struct Dims {
    b: usize,
    s: usize,
    d: usize,
    h: usize,
    dh: usize,
}

impl AttentionOp {
    fn dims(&self, shape: &Shape) -> Result<Dims> {
        let (b, s, d3) = shape.dims3()?;
        let d = d3 / 3;
        if d3 % 3 != 0 || d % self.heads != 0 {
            bail!("attention: packed width {d3} does not split into 3 x {} heads", self.heads);
        }
        if let Some(m) = &self.mask {
            if m.keys != s || (m.rows != 1 && m.rows != s) || m.values.len() != b * m.rows * s {
                bail!("attention: mask ({}, {}) for {b} x {s} tokens", m.rows, m.keys);
            }
        }
        Ok(Dims { b, s, d, h: self.heads, dh: d / self.heads })
    }

    /// Probabilities (S x S) of head `hi` of sample `bi`, before dropout.
    fn probs(&self, qkv: &[f32], dm: Dims, bi: usize, hi: usize) -> Vec<f32> {
        let Dims { s, d, dh, .. } = dm;
        let base = &qkv[bi * s * 3 * d..(bi + 1) * s * 3 * d];
        let q = Mat::new(&base[hi * dh..], 3 * d, 1);
        let k = Mat::new(&base[d + hi * dh..], 3 * d, 1);
        let mut p = product(q, k.t(), (s, s, dh), 1.0 / (dh as f32).sqrt(), Parallelism::None);
        for (r, row) in p.chunks_exact_mut(s).enumerate() {
            if let Some(m) = &self.mask {
                let mr = if m.rows == 1 { 0 } else { r };
                let off = (bi * m.rows + mr) * s;
                for (v, mv) in row.iter_mut().zip(&m.values[off..off + s]) {
                    *v += mv;
                }
            }
            let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let mut sum = 0f32;
            for v in row.iter_mut() {
                // a blocked key (mask -1e9) contributes exactly 0; skipping its exp saves the underflow path
                *v = if *v - max < -80.0 { 0.0 } else { (*v - max).exp() };
                sum += *v;
            }
            let inv = 1.0 / sum;
            row.iter_mut().for_each(|v| *v *= inv);
        }
        p
    }

    fn dropped(&self, p: &[f32], dm: Dims, bh: usize) -> Vec<f32> {
        match &self.dropout {
            Some(f) => p.iter().zip(&f[bh * dm.s * dm.s..(bh + 1) * dm.s * dm.s]).map(|(a, b)| a * b).collect(),
            None => p.to_vec(),
        }
    }
}

/// Run `f` for every (sample, head) pair, in parallel when several threads are allowed; results in order.
fn per_head<T: Send>(dm: Dims, f: impl Fn(usize, usize) -> T + Sync) -> Vec<T> {
    if candle_core::utils::get_num_threads() > 1 {
        (0..dm.b * dm.h).into_par_iter().map(|i| f(i / dm.h, i % dm.h)).collect()
    } else {
        (0..dm.b * dm.h).map(|i| f(i / dm.h, i % dm.h)).collect()
    }
}

impl CustomOp1 for AttentionOp {
    fn name(&self) -> &'static str {
        "etclip-attention"
    }

    fn cpu_fwd(&self, qkv: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let qkv = slice(qkv, l)?;
        let dm = self.dims(l.shape())?;
        let Dims { b, s, d, dh, h } = dm;
        let heads = per_head(dm, |bi, hi| {
            let p = self.probs(qkv, dm, bi, hi);
            let pd = self.dropped(&p, dm, bi * h + hi);
            let v = Mat::new(&qkv[bi * s * 3 * d + 2 * d + hi * dh..], 3 * d, 1);
            let o = product(Mat::new(&pd, s, 1), v, (s, dh, s), 1.0, Parallelism::None);
            (o, self.probs.is_some().then_some(p))
        });
        let mut out = vec![0f32; b * s * d];
        rows_mut(&mut out, s * d, |b0, block| {
            for (bi, sample) in (b0..).zip(block.chunks_exact_mut(s * d)) {
                for hi in 0..h {
                    let o = &heads[bi * h + hi].0;
                    for r in 0..s {
                        sample[r * d + hi * dh..][..dh].copy_from_slice(&o[r * dh..][..dh]);
                    }
                }
            }
        });
        if let Some(store) = &self.probs {
            *store.lock().expect("attention probabilities lock") = heads.into_iter().filter_map(|(_, p)| p).collect();
        }
        Ok((CpuStorage::F32(out), (b, s, d).into()))
    }

    fn bwd(&self, qkv_t: &Tensor, _out: &Tensor, g: &Tensor) -> Result<Option<Tensor>> {
        let dm = self.dims(qkv_t.shape())?;
        let Dims { b, s, d, dh, h } = dm;
        let probs = match &self.probs {
            Some(store) => std::mem::take(&mut *store.lock().expect("attention probabilities lock")),
            None => bail!("attention: backward of an op run without saving probabilities"),
        };
        let scale = 1.0 / (dh as f32).sqrt();
        let grads = read(qkv_t, |qkv| {
            read(g, |g| {
                Ok(per_head(dm, |bi, hi| {
                    let bh = bi * h + hi;
                    let p = &probs[bh];
                    let pd = self.dropped(p, dm, bh);
                    let base = &qkv[bi * s * 3 * d..(bi + 1) * s * 3 * d];
                    let q = Mat::new(&base[hi * dh..], 3 * d, 1);
                    let k = Mat::new(&base[d + hi * dh..], 3 * d, 1);
                    let v = Mat::new(&base[2 * d + hi * dh..], 3 * d, 1);
                    let go = Mat::new(&g[bi * s * d + hi * dh..], d, 1);
                    // dV = Pd^T dO; dP = (dO V^T) * dropout; dS = P * (dP - rowsum(dP * P)) / sqrt(dh)
                    let gv = product(Mat::new(&pd, s, 1).t(), go, (s, dh, s), 1.0, Parallelism::None);
                    let mut gs = product(go, v.t(), (s, s, dh), 1.0, Parallelism::None);
                    if let Some(f) = &self.dropout {
                        gs.iter_mut().zip(&f[bh * s * s..(bh + 1) * s * s]).for_each(|(a, b)| *a *= b);
                    }
                    for (gr, pr) in gs.chunks_exact_mut(s).zip(p.chunks_exact(s)) {
                        let dot: f32 = gr.iter().zip(pr).map(|(a, b)| a * b).sum();
                        gr.iter_mut().zip(pr).for_each(|(a, pv)| *a = pv * (*a - dot) * scale);
                    }
                    let gq = product(Mat::new(&gs, s, 1), k, (s, dh, s), 1.0, Parallelism::None);
                    let gk = product(Mat::new(&gs, s, 1).t(), q, (s, dh, s), 1.0, Parallelism::None);
                    [gq, gk, gv]
                }))
            })
        })?;
        let mut gqkv = vec![0f32; b * s * 3 * d];
        rows_mut(&mut gqkv, s * 3 * d, |b0, block| {
            for (bi, sample) in (b0..).zip(block.chunks_exact_mut(s * 3 * d)) {
                for hi in 0..h {
                    for (j, part) in grads[bi * h + hi].iter().enumerate() {
                        for r in 0..s {
                            sample[r * 3 * d + j * d + hi * dh..][..dh].copy_from_slice(&part[r * dh..][..dh]);
                        }
                    }
                }
            }
        });
        tensor(gqkv, (b, s, 3 * d)).map(Some)
    }
}

/// Multi-head self-attention from the packed projections (B, S, 3D) to the merged heads (B, S, D).
/// `dropout` holds factors for the (B, H, S, S) probabilities; `train` records the backward pass.
pub fn attention(qkv: &Tensor, heads: usize, mask: Option<AttnMask>, dropout: Option<Vec<f32>>, train: bool) -> Result<Tensor> {
    let qkv = qkv.contiguous()?;
    let (b, s, _) = qkv.dims3()?;
    if dropout.as_ref().is_some_and(|f| f.len() != b * heads * s * s) {
        bail!("attention: dropout factors do not match {b} x {heads} x {s} x {s}");
    }
    if train && qkv.track_op() {
        qkv.apply_op1(AttentionOp { heads, mask, dropout, probs: Some(Mutex::new(Vec::new())) })
    } else {
        qkv.apply_op1_no_bwd(&AttentionOp { heads, mask, dropout, probs: None })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Var, D};

    fn rand(rng: &mut crate::nn::Rng, shape: &[usize]) -> Tensor {
        let n = shape.iter().product();
        tensor((0..n).map(|_| rng.uniform() * 2.0 - 1.0).collect(), shape).unwrap()
    }

    fn close(a: &Tensor, b: &Tensor, tol: f32) {
        let diff = (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap();
        assert!(diff < tol, "max difference {diff}");
    }

    /// Gradients of sum(f(x) * r) for a fixed random r, through a fused and a reference forward.
    fn check(vars: &[&Var], fused: &Tensor, reference: &Tensor, rng: &mut crate::nn::Rng) {
        close(fused, reference, 1e-5);
        let r = rand(rng, fused.dims());
        let gf = (fused * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let gr = (reference * &r).unwrap().sum_all().unwrap().backward().unwrap();
        for v in vars {
            close(gf.get(v.as_tensor()).expect("fused gradient"), gr.get(v.as_tensor()).expect("reference gradient"), 1e-4);
        }
    }

    #[test]
    fn linear_and_layer_norm_match_candle_with_gradients() {
        let mut rng = crate::nn::Rng::new(5);
        let x = Var::from_tensor(&rand(&mut rng, &[2, 3, 8])).unwrap();
        let w = Var::from_tensor(&rand(&mut rng, &[5, 8])).unwrap();
        let b = Var::from_tensor(&rand(&mut rng, &[5])).unwrap();
        let fused = linear(&x, &w, &b, true).unwrap();
        let reference = x.broadcast_matmul(&w.t().unwrap()).unwrap().broadcast_add(&b).unwrap();
        check(&[&x, &w, &b], &fused, &reference, &mut rng);

        let w = Var::from_tensor(&rand(&mut rng, &[8])).unwrap();
        let bias = Var::from_tensor(&rand(&mut rng, &[8])).unwrap();
        let fused = layer_norm(&x, &w, &bias, 1e-5, true).unwrap();
        let reference = candle_nn::ops::layer_norm_slow(&x, &w, &bias, 1e-5).unwrap();
        check(&[&x, &w, &bias], &fused, &reference, &mut rng);
    }

    #[test]
    fn attention_matches_candle_with_gradients() {
        let mut rng = crate::nn::Rng::new(9);
        let (b, s, h, dh) = (2, 5, 2, 3);
        let d = h * dh;
        let qkv = Var::from_tensor(&rand(&mut rng, &[b, s, 3 * d])).unwrap();
        let mask: Vec<f32> = (0..b * s * s).map(|i| if (i % s) > (i / s) % s { -1e9 } else { 0.0 }).collect();
        let factors: Vec<f32> = (0..b * h * s * s).map(|_| if rng.uniform() < 0.2 { 0.0 } else { 1.25 }).collect();
        let fused = attention(&qkv, h, Some(AttnMask { values: mask.clone().into(), rows: s, keys: s }), Some(factors.clone()), true).unwrap();

        let split = qkv.reshape((b, s, 3, h, dh)).unwrap().permute((2, 0, 3, 1, 4)).unwrap();
        let part = |i: usize| split.get(i).unwrap().contiguous().unwrap();
        let scores = (part(0).matmul(&part(1).t().unwrap()).unwrap() / (dh as f64).sqrt()).unwrap();
        let scores = scores.broadcast_add(&tensor(mask, (b, 1, s, s)).unwrap()).unwrap();
        let p = candle_nn::ops::softmax(&scores, D::Minus1).unwrap();
        let p = (p * tensor(factors, (b, h, s, s)).unwrap()).unwrap();
        let reference = p.matmul(&part(2)).unwrap().transpose(1, 2).unwrap().reshape((b, s, d)).unwrap();
        check(&[&qkv], &fused, &reference, &mut rng);
    }
}
