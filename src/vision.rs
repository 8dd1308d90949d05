//! The frozen visual backbone: a small CNN whose 7x7 feature map stands in for E.T.'s ResNet-50 layer-4
//! features (no pretrained weights are available here). `etclip pretrain-vision` trains it on stub
//! renders to predict which object classes are where (and, with `--depth-weight`, how far each patch
//! is), then it is frozen and its features cached.
//!
//! Features are channels-last, `[cells, channels]` per frame, the layout `policy::et` reads.
//!
//! The oracle backbone (`pretrain-vision --oracle`) has no weights: its features are what the CNN is
//! trained to see, read exactly off [`oracle_frame`]s (each cell's class shares and mean depth), so an
//! E.T. trained on them shows how far perfect vision would take the policy.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};
use std::sync::OnceLock;

use candle_core::{DType, Device, Module, Result, Tensor, D};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use crate::agent::Sight;
use crate::sim::{DepthMap, Frame, InstanceMap};
use crate::vocab::{object_id_class, vocab};

/// Channels of one feature cell (the last conv's width).
pub const FEATURE_CHANNELS: usize = 64;
/// Feature cells per frame (a 7x7 grid, as E.T.'s).
pub const FEATURE_CELLS: usize = 49;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BackboneConfig {
    /// Frames are area-resized to image_size x image_size before the convolutions.
    pub image_size: usize,
    /// Output channels of the four stride-2 4x4 convolutions (image_size / 16 cells per side).
    pub channels: [usize; 4],
    /// The frames it reads: RGB renders through the CNN, or oracle frames read exactly (no weights;
    /// `channels` unused).
    #[serde(default)]
    pub sight: Sight,
}

impl Default for BackboneConfig {
    fn default() -> Self {
        Self { image_size: 112, channels: [16, 32, 64, FEATURE_CHANNELS], sight: Sight::Rgb }
    }
}

impl BackboneConfig {
    /// The weightless backbone of oracle frames, on the CNN's 7x7 grid.
    pub fn oracle() -> Self {
        Self { sight: Sight::Oracle, ..Self::default() }
    }
    pub fn grid(&self) -> usize {
        self.image_size / 16
    }
    pub fn cells(&self) -> usize {
        self.grid().pow(2)
    }
    pub fn feature_channels(&self) -> usize {
        match self.sight {
            Sight::Rgb => self.channels[3],
            // every class's share of the cell, then its mean depth over MAX_DEPTH
            Sight::Oracle => vocab().object_classes.len() + 1,
        }
    }
}

/// A 4x4 stride-2 convolution with padding 1 (PyTorch's `Conv2d(c_in, c_out, 4, 2, 1)` weights), on
/// channels-last maps, as one matmul: the padded input folded space-to-depth (each 2x2 block one cell of
/// 4 * c_in channels), its four 2x2 shifts side by side (im2col), times the kernel rearranged to match.
/// Its backward is two matmuls; candle's conv2d backward on CPU took nearly all of pretrain-vision's time.
/// Inference computes candle's conv2d instead ([`Conv4x4s2::forward_planar`]): its forward is faster than the
/// folding's strided copies (feature caching took 2.3x as long through them), and the two agree to 1e-5 (tested).
#[derive(Debug, Clone)]
struct Conv4x4s2 {
    /// (c_out, c_in, 4, 4), as conv2d names and lays it out.
    weight: Tensor,
    bias: Tensor,
    /// The weights as [`Conv4x4s2::forward_planar`] multiplies them, made at its first call: only a frozen
    /// backbone featurises frames (every caller loads a checkpoint first; training runs `forward`).
    planar: OnceLock<(Tensor, Vec<f32>)>,
}

impl Conv4x4s2 {
    fn new(c_in: usize, c_out: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self { weight: vb.get((c_out, c_in, 4, 4), "weight")?, bias: vb.get(c_out, "bias")?, planar: OnceLock::new() })
    }

    /// (N, H, W, C_in) -> (N, H/2, W/2, C_out); H and W even.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (n, h, w, c) = x.dims4()?;
        let c_out = self.weight.dim(0)?;
        let (a, b) = (h / 2 + 1, w / 2 + 1);
        // padded[2a' + sy, 2b' + sx] -> folded[a', b', (sy, sx, c)]
        let folded = x.pad_with_zeros(1, 1, 1)?.pad_with_zeros(2, 1, 1)?.reshape((n, a, 2, b, 2, c))?.permute((0, 1, 3, 2, 4, 5))?;
        let folded = folded.contiguous()?.reshape((n, a, b, 4 * c))?;
        // output (i, j) reads folded cells (i + dy, j + dx): kernel tap (2 dy + sy, 2 dx + sx)
        let shift = |dy: usize, dx: usize| folded.narrow(1, dy, a - 1)?.narrow(2, dx, b - 1);
        let cols = Tensor::cat(&[shift(0, 0)?, shift(0, 1)?, shift(1, 0)?, shift(1, 1)?], 3)?.reshape((n * (a - 1) * (b - 1), 16 * c))?;
        let kernel = self.weight.reshape((c_out, c, 2, 2, 2, 2))?.permute((0, 2, 4, 3, 5, 1))?.reshape((c_out, 16 * c))?;
        cols.matmul(&kernel.t()?)?.broadcast_add(&self.bias)?.reshape((n, a - 1, b - 1, c_out))
    }

    /// The convolution and ReLU on one (C_in, H, W) map, for inference: candle's conv2d + bias + ReLU to the bit
    /// (the feature caches were made with them), without conv2d's layout conversions and scattered copies.
    /// conv2d gathers the taps of at most [`CONV2D_TILE`] output pixels into a (16 C_in, tile) matrix, rows in
    /// (ky, kx, c) order, and multiplies the kernel flattened in that order by it; the same products, through
    /// the same matmul on the same shapes, add up in the same order.
    fn forward_planar(&self, x: &[f32], (h, w): (usize, usize)) -> Result<Vec<f32>> {
        let (c_out, c_in) = self.weight.dims4().map(|(o, i, _, _)| (o, i))?;
        if self.planar.get().is_none() {
            let kernel = self.weight.permute((0, 2, 3, 1))?.contiguous()?.reshape((c_out, 16 * c_in))?;
            let _ = self.planar.set((kernel, self.bias.to_vec1::<f32>()?));
        }
        let (kernel, bias) = self.planar.get().expect("set above");
        let (oh, ow) = (h / 2, w / 2);
        let pixels = oh * ow;
        let mut out = vec![0f32; c_out * pixels];
        for start in (0..pixels).step_by(CONV2D_TILE) {
            let tile = CONV2D_TILE.min(pixels - start);
            let mut cols = vec![0f32; 16 * c_in * tile];
            for (r, row) in cols.chunks_exact_mut(tile).enumerate() {
                let (ky, kx, plane) = (r / c_in / 4, r / c_in % 4, &x[r % c_in * h * w..][..h * w]);
                // output (oy, ox) reads input (2 oy + ky - 1, 2 ox + kx - 1), zero outside (padding 1); a run
                // of the tile's pixels on one output row at a time
                let mut t = 0;
                while t < tile {
                    let (oy, ox0) = ((start + t) / ow, (start + t) % ow);
                    let run = (ow - ox0).min(tile - t);
                    let iy = (2 * oy + ky).wrapping_sub(1);
                    if iy < h {
                        // ix = 2 ox + kx - 1 falls off the left edge at ox = 0 (kx = 0), the right at ox = ow - 1 (kx = 3)
                        let (lo, hi) = (ox0.max(usize::from(kx == 0)), (ox0 + run).min(ow - usize::from(kx == 3)));
                        if lo < hi {
                            let src = plane[iy * w + 2 * lo + kx - 1..].iter().step_by(2);
                            for (v, &p) in row[t + lo - ox0..t + hi - ox0].iter_mut().zip(src) {
                                *v = p;
                            }
                        }
                    }
                    t += run;
                }
            }
            let prod = kernel.matmul(&Tensor::from_vec(cols, (16 * c_in, tile), &Device::Cpu)?)?.flatten_all()?.to_vec1::<f32>()?;
            for (c, (got, b)) in prod.chunks_exact(tile).zip(bias).enumerate() {
                for (o, &p) in out[c * pixels + start..][..tile].iter_mut().zip(got) {
                    *o = (p + b).max(0.0);
                }
            }
        }
        Ok(out)
    }
}

/// Output pixels per matmul in candle's CPU conv2d (its `conv2d_tiled`): the tile fixes the matmul's shape,
/// and with it the order in which its sums add up.
const CONV2D_TILE: usize = 512;

/// Four 4x4 stride-2 convolutions with ReLU.
#[derive(Debug, Clone)]
pub struct Backbone {
    cfg: BackboneConfig,
    convs: Vec<Conv4x4s2>,
}

impl Backbone {
    pub fn new(cfg: &BackboneConfig, vb: VarBuilder) -> Result<Self> {
        let mut c_in = 3;
        let mut convs = Vec::new();
        let layers = if cfg.sight == Sight::Rgb { &cfg.channels[..] } else { &[] };
        for (i, &c_out) in layers.iter().enumerate() {
            convs.push(Conv4x4s2::new(c_in, c_out, vb.pp(format!("conv{i}")))?);
            c_in = c_out;
        }
        Ok(Self { cfg: cfg.clone(), convs })
    }

    pub fn config(&self) -> &BackboneConfig {
        &self.cfg
    }

    /// Images (N, 3, S, S) in [0, 1] -> feature maps (N, S/16, S/16, C), channels-last, for training.
    pub fn feature_map(&self, images: &Tensor) -> Result<Tensor> {
        let mut x = ((images - 0.5)? * 4.0)?.permute((0, 2, 3, 1));
        for conv in &self.convs {
            x = conv.forward(&x?)?.relu();
        }
        x
    }

    /// Frames -> features (N, cells, channels), channels-last, rounded to f16: the precision of the
    /// feature cache, so features computed live during evaluation equal the cached training features.
    pub fn features(&self, frames: &[&Frame]) -> Result<Tensor> {
        if self.cfg.sight == Sight::Oracle {
            return self.oracle_features(frames);
        }
        let s = self.cfg.image_size;
        let each = frames.iter().map(|f| area_sums(f, s)).map(|(sums, counts)| self.rgb_features(&sums, &counts)).collect::<Result<Vec<_>>>()?;
        Tensor::stack(&each, 0)
    }

    /// One RGB frame's features (cells, channels) from its [`area_sums`] at `image_size`, as [`features`](Self::features).
    pub fn rgb_features(&self, sums: &[u32], counts: &[u32]) -> Result<Tensor> {
        // as `(images - 0.5) * 4`: candle's affine maps v to v * 1 + -0.5, then to v * 4 + 0
        let mut x: Vec<f32> = area_values(sums, counts).map(|v| (v - 0.5) * 4.0).collect();
        let mut side = self.cfg.image_size;
        for conv in &self.convs {
            x = conv.forward_planar(&x, (side, side))?;
            side /= 2;
        }
        // (channels, cells) -> (cells, channels)
        let (cells, channels) = (side * side, self.cfg.feature_channels());
        let x: Vec<f32> = (0..cells * channels).map(|i| x[i % channels * cells + i / channels]).collect();
        Tensor::from_vec(x, (cells, channels), &Device::Cpu)?.to_dtype(DType::F16)?.to_dtype(DType::F32)
    }

    /// Oracle frames -> each cell's class shares and mean depth (over [`MAX_DEPTH`]), as [`features`](Self::features).
    fn oracle_features(&self, frames: &[&Frame]) -> Result<Tensor> {
        let (grid, classes) = (self.cfg.grid(), vocab().object_classes.len());
        let mut data = Vec::with_capacity(frames.len() * grid * grid * (classes + 1));
        for f in frames {
            let (w, h) = (f.width, f.height);
            let shares = cell_shares(w, h, grid, classes, |p| f.rgb[3 * p] as usize);
            let depths = cell_means(w, h, grid, |p| f.rgb[3 * p + 1] as f32 / 255.0);
            for (cell, depth) in shares.chunks(classes).zip(depths) {
                data.extend_from_slice(cell);
                data.push(depth);
            }
        }
        Tensor::from_vec(data, (frames.len(), grid * grid, classes + 1), &Device::Cpu)?.to_dtype(DType::F16)?.to_dtype(DType::F32)
    }

}

/// Box-filter resize of an RGB frame to s x s, channels first, values in [0, 1].
pub fn resize_area_chw(f: &Frame, s: usize) -> Vec<f32> {
    let (sums, counts) = area_sums(f, s);
    area_values(&sums, &counts).collect()
}

/// An RGB frame box-filtered to s x s: each box's channel sums, channels first, and each box's pixel count
/// (row-major). Exact integers, and all that the CNN reads of a frame.
pub fn area_sums(f: &Frame, s: usize) -> (Vec<u32>, Vec<u32>) {
    let span = |o: usize, len: usize| (o * len / s, ((o + 1) * len / s).max(o * len / s + 1));
    // the columns' spans once, not per pixel: integer divisions cost more than the pixels' sums
    let cols: Vec<(usize, usize)> = (0..s).map(|ox| span(ox, f.width)).collect();
    let (mut sums, mut counts) = (vec![0u32; 3 * s * s], vec![0u32; s * s]);
    // a box row's pixel rows summed first (one long loop), then each box's columns of that
    let mut rows = vec![0u32; 3 * f.width];
    for oy in 0..s {
        let (y0, y1) = span(oy, f.height);
        rows.fill(0);
        for y in y0..y1 {
            for (acc, &v) in rows.iter_mut().zip(&f.rgb[y * f.width * 3..][..f.width * 3]) {
                *acc += v as u32;
            }
        }
        for (ox, &(x0, x1)) in cols.iter().enumerate() {
            let mut acc = [0u32; 3];
            for px in rows[x0 * 3..x1 * 3].chunks_exact(3) {
                for c in 0..3 {
                    acc[c] += px[c];
                }
            }
            for c in 0..3 {
                sums[(c * s + oy) * s + ox] = acc[c];
            }
            counts[oy * s + ox] = ((y1 - y0) * (x1 - x0)) as u32;
        }
    }
    (sums, counts)
}

/// [`area_sums`] as values in [0, 1], channels first.
fn area_values<'a>(sums: &'a [u32], counts: &'a [u32]) -> impl Iterator<Item = f32> + 'a {
    sums.iter().zip(counts.iter().cycle()).map(|(&v, &n)| v as f32 / (n as f32 * 255.0))
}

/// A frozen backbone's features by frame, for the frames a closed loop sees again: a turn back, a refused
/// move, and the same start poses across a split's episodes (two thirds of valid_unseen's frames with the
/// shipped checkpoint). Keyed by the frame's [`area_sums`], so a hit is exact; when full, the least
/// recently used frame goes.
#[derive(Default)]
pub struct FeatureMemo {
    /// The features and when they were last asked for.
    seen: HashMap<(usize, usize, Vec<u32>), (Tensor, u64), BuildHasherDefault<WordHasher>>,
    clock: u64,
}

/// Frames a [`FeatureMemo`] holds: about 40 MB at 112 x 112 (the key is 150 KB).
const MEMO_FRAMES: usize = 256;

impl FeatureMemo {
    /// The frame's RGB features (cells, channels), from the memo or `backbone`.
    pub fn features(&mut self, backbone: &Backbone, f: &Frame) -> Result<Tensor> {
        // the box counts follow from the frame's size
        let (sums, counts) = area_sums(f, backbone.cfg.image_size);
        let key = (f.width, f.height, sums);
        self.clock += 1;
        if let Some((t, used)) = self.seen.get_mut(&key) {
            *used = self.clock;
            return Ok(t.clone());
        }
        let features = backbone.rgb_features(&key.2, &counts)?;
        if self.seen.len() >= MEMO_FRAMES {
            let oldest = self.seen.values().map(|&(_, used)| used).min();
            self.seen.retain(|_, (_, used)| Some(*used) != oldest);
        }
        self.seen.insert(key, (features.clone(), self.clock));
        Ok(features)
    }
}

/// FxHash over 8-byte words: std's SipHash of a memo key took a tenth of the CNN's time.
#[derive(Default)]
struct WordHasher(u64);

impl Hasher for WordHasher {
    fn write(&mut self, bytes: &[u8]) {
        for c in bytes.chunks(8) {
            let mut w = [0u8; 8];
            w[..c.len()].copy_from_slice(c);
            self.0 = (self.0.rotate_left(5) ^ u64::from_le_bytes(w)).wrapping_mul(0x517c_c1b7_2722_0a95);
        }
    }
    fn finish(&self) -> u64 {
        self.0
    }
}

/// Share of a feature cell's patch a class needs to count as named there when scoring (2%: a sliver at a
/// patch edge names nothing).
const MIN_CELL_SHARE: f32 = 0.02;

/// Per cell of a `grid` x `grid` grid over a `width` x `height` image (row-major), the share of its pixels
/// of each class (`classes` shares per cell); `class_at` gives a pixel's class, out of range counting as 0.
fn cell_shares(width: usize, height: usize, grid: usize, classes: usize, class_at: impl Fn(usize) -> usize) -> Vec<f32> {
    let mut counts = vec![0usize; grid * grid * classes];
    for y in 0..height {
        let gy = y * grid / height;
        for x in 0..width {
            let c = class_at(y * width + x);
            counts[(gy * grid + x * grid / width) * classes + if c < classes { c } else { 0 }] += 1;
        }
    }
    counts
        .chunks(classes)
        .flat_map(|cell| {
            let total = cell.iter().sum::<usize>().max(1) as f32;
            cell.iter().map(move |&n| n as f32 / total)
        })
        .collect()
}

/// Per cell (as [`cell_shares`]), the mean of `value_at` over its pixels.
fn cell_means(width: usize, height: usize, grid: usize, value_at: impl Fn(usize) -> f32) -> Vec<f32> {
    let mut sums = vec![(0f64, 0usize); grid * grid];
    for y in 0..height {
        let gy = y * grid / height;
        for x in 0..width {
            let cell = &mut sums[gy * grid + x * grid / width];
            cell.0 += value_at(y * width + x) as f64;
            cell.1 += 1;
        }
    }
    sums.into_iter().map(|(s, n)| (s / n.max(1) as f64) as f32).collect()
}

/// Each instance label's object class, 0 (None) for colours of no object (walls, floor).
fn label_classes(inst: &InstanceMap) -> Vec<usize> {
    inst.ids.iter().map(|id| id.as_deref().and_then(object_id_class).unwrap_or(0)).collect()
}

/// Per feature cell (row-major, `grid` x `grid` patches of the frame), each object class's share of the
/// patch's pixels, class 0 (None) for pixels of no object (walls, floor): dense pretraining targets, a
/// 7x7 semantic segmentation, exact from the simulator's instance segmentation.
pub fn cell_labels(inst: &InstanceMap, grid: usize) -> Vec<Vec<(u32, f32)>> {
    let (class_of, classes) = (label_classes(inst), vocab().object_classes.len());
    let shares = cell_shares(inst.width, inst.height, grid, classes, |p| class_of.get(inst.labels[p] as usize).copied().unwrap_or(0));
    shares.chunks(classes).map(|cell| cell.iter().enumerate().filter(|(_, &w)| w > 0.0).map(|(c, &w)| (c as u32, w)).collect()).collect()
}

/// Depths beyond this count as this far (metres): past a few cells, distance no longer changes a move.
pub const MAX_DEPTH: f32 = 5.0;

/// A depth in metres clipped to [0, MAX_DEPTH] (no reading counts as far).
fn clipped(d: f32) -> f32 {
    if d.is_finite() {
        d.clamp(0.0, MAX_DEPTH)
    } else {
        MAX_DEPTH
    }
}

/// Per feature cell (row-major, as [`cell_labels`]), the mean depth of its patch in metres, each pixel
/// clipped to [`MAX_DEPTH`]. Walls and floor have no class, so without these targets nothing tells the
/// backbone how far the wall ahead is, which is what a MoveAhead needs.
pub fn cell_depths(depth: &DepthMap, grid: usize) -> Vec<f32> {
    cell_means(depth.width, depth.height, grid, |p| clipped(depth.metres[p]))
}

/// What a perfect detector sees, as a frame the size of the instance map: red is each pixel's object
/// class index (0 for walls and floor), green its depth in 1/255ths of [`MAX_DEPTH`], blue 0. Every
/// backend gives instance masks and depth, so every backend gives oracle frames.
pub fn oracle_frame(inst: &InstanceMap, depth: &DepthMap) -> Frame {
    let (w, h) = (inst.width, inst.height);
    let class_of = label_classes(inst);
    let mut rgb = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        let dy = y * depth.height / h.max(1);
        for x in 0..w {
            let class = class_of.get(inst.labels[y * w + x] as usize).copied().unwrap_or(0);
            let d = depth.metres.get(dy * depth.width + x * depth.width / w.max(1)).copied().unwrap_or(f32::INFINITY);
            rgb.extend([class as u8, (clipped(d) / MAX_DEPTH * 255.0).round() as u8, 0]);
        }
    }
    Frame { width: w, height: h, rgb }
}

/// Frames resized for pretraining (u8, channels first) with their per-cell class shares and depths.
#[derive(Debug, Default)]
pub struct LabelledImages {
    pub size: usize,
    /// Label cells per side (the backbone's feature grid).
    pub grid: usize,
    pixels: Vec<u8>,
    /// Per frame, (cell, class, share) triples.
    labels: Vec<Vec<(u16, u16, f32)>>,
    /// Per frame, its [`cell_depths`] (grid x grid).
    depths: Vec<f32>,
}

impl LabelledImages {
    pub fn new(cfg: &BackboneConfig) -> Self {
        Self { size: cfg.image_size, grid: cfg.image_size / 16, ..Self::default() }
    }

    /// A frame with its [`cell_labels`] and [`cell_depths`].
    pub fn push(&mut self, frame: &Frame, cells: &[Vec<(u32, f32)>], depths: &[f32]) {
        assert_eq!(cells.len(), self.grid * self.grid, "cell labels for a {0}x{0} grid", self.grid);
        assert_eq!(depths.len(), self.grid * self.grid, "cell depths for a {0}x{0} grid", self.grid);
        self.depths.extend_from_slice(depths);
        self.pixels.extend(resize_area_chw(frame, self.size).into_iter().map(|v| (v * 255.0).round() as u8));
        self.labels.push(cells.iter().enumerate().flat_map(|(i, cs)| cs.iter().map(move |&(c, w)| (i as u16, c as u16, w))).collect());
    }

    pub fn len(&self) -> usize {
        self.labels.len()
    }

    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    /// The median cell depth: the best constant guess under an L1 loss.
    fn median_depth(&self) -> f32 {
        let mut sorted = self.depths.clone();
        sorted.sort_by(f32::total_cmp);
        sorted.get(sorted.len() / 2).copied().unwrap_or(0.0)
    }

    /// Images (B, 3, S, S) in [0, 1], per-cell class shares (B, G, G, classes) and depths (B, G, G, 1).
    fn batch(&self, idx: &[usize], classes: usize) -> Result<(Tensor, Tensor, Tensor)> {
        let (n, cells) = (3 * self.size * self.size, self.grid * self.grid);
        let mut px = Vec::with_capacity(idx.len() * n);
        let mut hot = vec![0f32; idx.len() * cells * classes];
        let mut depths = Vec::with_capacity(idx.len() * cells);
        for (b, &i) in idx.iter().enumerate() {
            px.extend(self.pixels[i * n..(i + 1) * n].iter().map(|&v| v as f32 / 255.0));
            for &(cell, c, w) in &self.labels[i] {
                hot[(b * cells + cell as usize) * classes + c as usize] = w;
            }
            depths.extend_from_slice(&self.depths[i * cells..(i + 1) * cells]);
        }
        let (s, g, b) = (self.size, self.grid, idx.len());
        Ok((
            Tensor::from_vec(px, (b, 3, s, s), &Device::Cpu)?,
            Tensor::from_vec(hot, (b, g, g, classes), &Device::Cpu)?,
            Tensor::from_vec(depths, (b, g, g, 1), &Device::Cpu)?,
        ))
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PretrainOptions {
    pub epochs: usize,
    pub batch_size: usize,
    pub lr: f64,
    pub seed: u64,
    /// Weight of the per-cell depth loss (L1, metres) beside the class loss; 0 trains no depth head.
    #[serde(default)]
    pub depth_weight: f32,
}

impl Default for PretrainOptions {
    fn default() -> Self {
        Self { epochs: 5, batch_size: 32, lr: 1e-3, seed: 1, depth_weight: 0.0 }
    }
}

/// PyTorch's default conv/linear init: uniform ±1/sqrt(fan_in), zero biases.
pub fn init_rule(name: &str, dims: &[usize]) -> crate::nn::Init {
    if name.ends_with("bias") {
        crate::nn::Init::Zeros
    } else {
        crate::nn::Init::Uniform(1.0 / (dims[1..].iter().product::<usize>() as f32).sqrt())
    }
}

/// The pretraining heads, linear maps from a feature cell's channels shared by every cell (1x1
/// convolutions): to the 82 class logits and, when depth is trained, to the cell's depth in metres.
/// Dropped after pretraining; kept only to score held-out renders.
pub struct CellHead {
    classes: candle_nn::Linear,
    depth: Option<candle_nn::Linear>,
}

impl CellHead {
    /// Images (B, 3, S, S) -> per-cell class logits (B, G, G, classes) and depths (B, G, G, 1).
    pub fn forward(&self, backbone: &Backbone, images: &Tensor) -> Result<(Tensor, Option<Tensor>)> {
        let features = backbone.feature_map(images)?;
        Ok((self.classes.forward(&features)?, self.depth.as_ref().map(|d| d.forward(&features)).transpose()?))
    }
}

/// Train a fresh backbone to name the object classes in each feature cell's patch (cross-entropy against
/// the patch's class shares), so that its 7x7 features say what is where, not only what is in view;
/// returns the backbone's weights, the head, and the mean loss of each epoch.
pub fn pretrain(
    cfg: &BackboneConfig,
    data: &LabelledImages,
    opts: &PretrainOptions,
    mut progress: impl FnMut(usize, usize, f32),
) -> Result<(candle_nn::VarMap, CellHead, Vec<f32>)> {
    use crate::nn::{init_seeded, named_vars, var_builder, AdamW, Rng};
    let classes = crate::vocab::vocab().object_classes.len();
    let bb_vm = candle_nn::VarMap::new();
    let backbone = Backbone::new(cfg, var_builder(&bb_vm))?;
    let head_vm = candle_nn::VarMap::new();
    let vb = var_builder(&head_vm);
    let depth = (opts.depth_weight > 0.0).then(|| candle_nn::linear(cfg.feature_channels(), 1, vb.pp("depth_head"))).transpose()?;
    let head = CellHead { classes: candle_nn::linear(cfg.feature_channels(), classes, vb.pp("head"))?, depth };
    init_seeded(&bb_vm, opts.seed, init_rule)?;
    init_seeded(&head_vm, opts.seed, init_rule)?;
    if head.depth.is_some() {
        // Start the depth head at the median depth: from zero, Adam's small steps take most of pretraining to
        // move the bias metres and the features learn nothing about depth meanwhile.
        let bias = head_vm.data().lock().expect("VarMap lock poisoned")["depth_head.bias"].clone();
        bias.set(&Tensor::new(&[data.median_depth()], &Device::Cpu)?)?;
    }
    let mut vars = named_vars(&bb_vm);
    vars.extend(named_vars(&head_vm));
    let mut opt = AdamW::new(vars, opts.lr, 0.0)?;
    let mut epoch_losses = Vec::new();
    for epoch in 0..opts.epochs {
        let mut order: Vec<usize> = (0..data.len()).collect();
        Rng::derived(opts.seed, &format!("vision-epoch{epoch}")).shuffle(&mut order);
        let (mut sum, mut n) = (0f32, 0usize);
        for (step, idx) in order.chunks(opts.batch_size).enumerate() {
            let (images, targets, depths) = data.batch(idx, classes)?;
            let (logits, depth) = head.forward(&backbone, &images)?;
            let mut loss = soft_cross_entropy(&logits, &targets)?;
            if let Some(depth) = depth {
                loss = (loss + ((depth - depths)?.abs()?.mean_all()? * opts.depth_weight as f64)?)?;
            }
            opt.step(&loss.backward()?)?;
            let l = loss.to_scalar::<f32>()?;
            sum += l;
            n += 1;
            progress(epoch, step, sum / n as f32);
        }
        epoch_losses.push(sum / n.max(1) as f32);
    }
    Ok((bb_vm, head, epoch_losses))
}

/// How well a backbone and its head name the classes of each cell of held-out frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellScores {
    pub frames: usize,
    /// Cells where some object class covers at least 2% of the patch.
    pub object_cells: usize,
    /// Share of those cells whose highest-scoring object class (None aside) covers 2% of the patch.
    pub top1: f32,
    /// The same for a constant guess of these frames' most frequent class: the chance line beside `top1`.
    pub top1_majority: f32,
    /// Share of all cells whose highest-scoring class (None included) covers most of the patch.
    pub dominant: f32,
    /// With a depth head: its mean absolute error per cell (metres), and that of the best constant (the
    /// median of these frames' cell depths), the chance line beside it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_mae: Option<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_mae_constant: Option<f32>,
}

/// Score `head` on `data` (batches of 64).
pub fn score_cells(backbone: &Backbone, head: &CellHead, data: &LabelledImages) -> Result<CellScores> {
    let classes = crate::vocab::vocab().object_classes.len();
    let (mut cells_seen, mut object_cells, mut hits, mut dominant) = (0usize, 0usize, 0usize, 0usize);
    let mut freq = vec![0usize; classes];
    let argmax = |xs: &[f32]| (0..xs.len()).max_by(|&a, &b| xs[a].total_cmp(&xs[b])).unwrap_or(0);
    let idx: Vec<usize> = (0..data.len()).collect();
    let mut depth_errors = Vec::new();
    for chunk in idx.chunks(64) {
        let (images, targets, depths) = data.batch(chunk, classes)?;
        let cells = chunk.len() * data.grid * data.grid;
        let (logits, depth) = head.forward(backbone, &images)?;
        if let Some(depth) = depth {
            depth_errors.extend((depth - depths)?.abs()?.flatten_all()?.to_vec1::<f32>()?);
        }
        let logits: Vec<Vec<f32>> = logits.reshape((cells, classes))?.to_vec2()?;
        let targets: Vec<Vec<f32>> = targets.reshape((cells, classes))?.to_vec2()?;
        for (l, t) in logits.iter().zip(&targets) {
            cells_seen += 1;
            dominant += (argmax(l) == argmax(t)) as usize;
            let named: Vec<usize> = (1..classes).filter(|&c| t[c] >= MIN_CELL_SHARE).collect();
            if named.is_empty() {
                continue;
            }
            object_cells += 1;
            hits += named.contains(&(1 + argmax(&l[1..]))) as usize;
            named.iter().for_each(|&c| freq[c] += 1);
        }
    }
    let share = |k: usize, n: usize| if n == 0 { 0.0 } else { k as f32 / n as f32 };
    let mean = |xs: &[f32]| xs.iter().map(|&x| x as f64).sum::<f64>() as f32 / xs.len().max(1) as f32;
    let (depth_mae, depth_mae_constant) = if head.depth.is_some() {
        let median = data.median_depth();
        (Some(mean(&depth_errors)), Some(mean(&data.depths.iter().map(|d| (d - median).abs()).collect::<Vec<_>>())))
    } else {
        (None, None)
    };
    Ok(CellScores {
        frames: data.len(),
        object_cells,
        top1: share(hits, object_cells),
        top1_majority: share(freq.iter().copied().max().unwrap_or(0), object_cells),
        dominant: share(dominant, cells_seen),
        depth_mae,
        depth_mae_constant,
    })
}

/// Cross-entropy of per-cell logits against the cells' class shares (soft targets), mean over cells.
fn soft_cross_entropy(logits: &Tensor, shares: &Tensor) -> Result<Tensor> {
    let max = logits.max_keepdim(D::Minus1)?.detach();
    let shifted = logits.broadcast_sub(&max)?;
    let log_z = shifted.exp()?.sum_keepdim(D::Minus1)?.log()?;
    let log_p = shifted.broadcast_sub(&log_z)?;
    (shares * log_p)?.sum(D::Minus1)?.mean_all()?.neg()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The convolution through candle's conv2d, (N, C_in, H, W) -> (N, C_out, H/2, W/2).
    fn conv2d(conv: &Conv4x4s2, x: &Tensor) -> Tensor {
        x.conv2d(&conv.weight, 1, 2, 1, 1).unwrap().broadcast_add(&conv.bias.reshape((1, (), 1, 1)).unwrap()).unwrap()
    }

    #[test]
    fn conv_as_one_matmul_is_candles_conv2d_and_trains() {
        let dev = Device::Cpu;
        let vm = candle_nn::VarMap::new();
        let conv = Conv4x4s2::new(3, 5, crate::nn::var_builder(&vm)).unwrap();
        crate::nn::init_seeded(&vm, 7, |_, _| crate::nn::Init::Uniform(0.5)).unwrap();
        let x = Tensor::rand(-1f32, 1., (2, 3, 10, 14), &dev).unwrap();
        let want = conv2d(&conv, &x);
        let got = conv.forward(&x.permute((0, 2, 3, 1)).unwrap()).unwrap().permute((0, 3, 1, 2)).unwrap();
        assert_eq!(got.dims(), &[2, 5, 5, 7]);
        let diff = (got - &want).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(diff < 1e-5, "max |matmul conv - conv2d| = {diff}");
        let grads = conv.forward(&x.permute((0, 2, 3, 1)).unwrap()).unwrap().sqr().unwrap().sum_all().unwrap().backward().unwrap();
        for (name, var) in crate::nn::named_vars(&vm) {
            let g = grads.get(&var).unwrap_or_else(|| panic!("{name} gets no gradient"));
            assert!(g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0, "{name}");
        }
    }

    #[test]
    fn features_are_candles_conv2d_features_to_the_bit_memo_or_not() {
        // the feature caches were made through candle's conv2d, batches of 32 frames, and are checked exactly
        let vm = candle_nn::VarMap::new();
        let bb = Backbone::new(&BackboneConfig::default(), crate::nn::var_builder(&vm)).unwrap();
        // PyTorch's init with non-zero biases
        crate::nn::init_seeded(&vm, 3, |n, d| if n.ends_with("bias") { crate::nn::Init::Uniform(0.1) } else { init_rule(n, d) }).unwrap();
        let mut state = 12345u64;
        let frames: Vec<Frame> = (0..3)
            .map(|k| Frame {
                width: 300,
                height: 300,
                rgb: (0..300 * 300 * 3)
                    .map(|i| {
                        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                        // noise, then smooth gradients (how renders look)
                        if k == 0 { (state >> 56) as u8 } else { ((i / 3 % 300 + k * i / 900) % 256) as u8 }
                    })
                    .collect(),
            })
            .collect();
        let refs: Vec<&Frame> = frames.iter().collect();
        let s = bb.cfg.image_size;
        let images: Vec<f32> = refs.iter().flat_map(|f| resize_area_chw(f, s)).collect();
        let mut x = ((Tensor::from_vec(images, (3, 3, s, s), &Device::Cpu).unwrap() - 0.5).unwrap() * 4.0).unwrap();
        for conv in &bb.convs {
            x = conv2d(conv, &x).relu().unwrap();
        }
        let want = x.reshape((3, 64, 49)).unwrap().transpose(1, 2).unwrap().to_dtype(DType::F16).unwrap().to_dtype(DType::F32).unwrap();
        let want = want.to_vec3::<f32>().unwrap();
        assert_eq!(bb.features(&refs).unwrap().to_vec3::<f32>().unwrap(), want);
        assert_eq!(bb.features(&refs[1..2]).unwrap().to_vec3::<f32>().unwrap()[0], want[1]);
        // and through the memo, a frame seen again included
        let mut memo = FeatureMemo::default();
        for k in [1, 0, 1, 2, 0] {
            assert_eq!(memo.features(&bb, refs[k]).unwrap().to_vec2::<f32>().unwrap(), want[k]);
        }
        assert_eq!(memo.seen.len(), 3);
        assert!(want.iter().flatten().flatten().any(|&v| v > 0.0));
    }

    #[test]
    fn area_resize_averages_each_box_of_pixels() {
        let mut state = 7u64;
        let mut byte = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 56) as u8
        };
        for (width, height, s) in [(300, 300, 112), (7, 5, 3), (20, 30, 16), (3, 3, 5)] {
            let f = Frame { width, height, rgb: (0..width * height * 3).map(|_| byte()).collect() };
            let got = resize_area_chw(&f, s);
            for (c, oy, ox) in (0..3).flat_map(|c| (0..s).flat_map(move |oy| (0..s).map(move |ox| (c, oy, ox)))) {
                let (y0, y1) = (oy * height / s, ((oy + 1) * height / s).max(oy * height / s + 1));
                let (x0, x1) = (ox * width / s, ((ox + 1) * width / s).max(ox * width / s + 1));
                let sum: u32 = (y0..y1).flat_map(|y| (x0..x1).map(move |x| (y, x))).map(|(y, x)| f.rgb[(y * width + x) * 3 + c] as u32).sum();
                assert_eq!(got[(c * s + oy) * s + ox], sum as f32 / (((y1 - y0) * (x1 - x0)) as f32 * 255.0));
            }
        }
    }

    #[test]
    fn oracle_features_are_the_cells_true_class_shares_and_depth() {
        // 14 x 14 pixels: a Mug (label 1) over the top-left cell's left half, a wall (label 0, no object)
        // elsewhere; depth 1 m on the Mug, 2.5 m on the wall, nothing read in the last two rows (the last row of cells).
        let ids = vec![None, Some("Mug|+01.00|+00.90|-01.00".to_string())];
        let mut labels = vec![0u32; 14 * 14];
        labels[0] = 1;
        labels[14] = 1;
        let inst = InstanceMap { width: 14, height: 14, labels, ids };
        let mut metres: Vec<f32> = inst.labels.iter().map(|&l| if l == 1 { 1.0 } else { 2.5 }).collect();
        metres[12 * 14..].fill(f32::NAN);
        let depth = DepthMap { width: 14, height: 14, metres };
        let frame = oracle_frame(&inst, &depth);
        let backbone = Backbone::new(&BackboneConfig::oracle(), crate::nn::var_builder(&candle_nn::VarMap::new())).unwrap();
        let f = backbone.features(&[&frame]).unwrap().get(0).unwrap().to_vec2::<f32>().unwrap();
        let classes = vocab().object_classes.len();
        assert_eq!((f.len(), f[0].len()), (49, classes + 1));
        // class shares: what the pretraining target says, cell for cell
        for (cell, labels) in cell_labels(&inst, 7).iter().enumerate() {
            let mut want = vec![0f32; classes];
            for &(c, w) in labels {
                want[c as usize] = w;
            }
            assert_eq!(f[cell][..classes], want[..], "cell {cell}");
        }
        assert_eq!(f[0][object_id_class("Mug|1").unwrap()], 0.5);
        // depth: the cell's mean over MAX_DEPTH, to the frame's 1/255 steps and the cache's f16
        for (cell, d) in cell_depths(&depth, 7).iter().enumerate() {
            assert!((f[cell][classes] - d / MAX_DEPTH).abs() < 0.003, "cell {cell}: {} against {d}", f[cell][classes]);
        }
        assert_eq!(f[48][classes], 1.0, "no depth reading counts as far");
    }

    #[test]
    fn cell_depths_are_each_patchs_mean_clipped_depth() {
        // 14 x 14 pixels on a 7 x 7 grid: cell 0 at 1 m and 3 m, cell 1 past the clip, the rest at 2 m.
        let mut metres = vec![2.0f32; 14 * 14];
        metres[..2].copy_from_slice(&[1.0, 3.0]);
        metres[14..16].copy_from_slice(&[1.0, 3.0]);
        metres[2..4].copy_from_slice(&[f32::INFINITY, 40.0]);
        metres[16..18].copy_from_slice(&[40.0, 40.0]);
        let cells = cell_depths(&DepthMap { width: 14, height: 14, metres }, 7);
        assert_eq!(cells.len(), 49);
        assert_eq!(cells[..3], [2.0, MAX_DEPTH, 2.0]);
        assert!(cells[2..].iter().all(|&d| d == 2.0));
    }

    #[test]
    fn the_depth_head_learns_depth_and_every_weight_trains() {
        // Frames whose brightness says how far they are: the depth head must beat a constant guess.
        let cfg = BackboneConfig { image_size: 32, channels: [4, 8, 8, 8], sight: Sight::Rgb };
        let mut data = LabelledImages::new(&cfg);
        let cells = data.grid * data.grid;
        for k in 0..16 {
            let grey = (k * 16) as u8;
            let frame = Frame { width: 32, height: 32, rgb: vec![grey; 32 * 32 * 3] };
            data.push(&frame, &vec![vec![(0, 1.0)]; cells], &vec![0.5 + k as f32 * 0.25; cells]);
        }
        let opts = PretrainOptions { epochs: 60, batch_size: 8, lr: 1e-2, seed: 3, depth_weight: 1.0 };
        let (vm, head, losses) = pretrain(&cfg, &data, &opts, |_, _, _| {}).unwrap();
        assert!(losses.last().unwrap() < &(losses[0] * 0.5), "{losses:?}");
        let scores = score_cells(&Backbone::new(&cfg, crate::nn::var_builder(&vm)).unwrap(), &head, &data).unwrap();
        let (mae, constant) = (scores.depth_mae.unwrap(), scores.depth_mae_constant.unwrap());
        assert!(mae < constant * 0.5, "depth error {mae} against a constant's {constant}");
        // Every backbone and head weight gets a gradient through the joint loss.
        let (images, targets, depths) = data.batch(&[0, 5, 15], crate::vocab::vocab().object_classes.len()).unwrap();
        let (logits, depth) = head.forward(&Backbone::new(&cfg, crate::nn::var_builder(&vm)).unwrap(), &images).unwrap();
        let loss = (soft_cross_entropy(&logits, &targets).unwrap() + (depth.unwrap() - depths).unwrap().abs().unwrap().mean_all().unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        for (name, var) in crate::nn::named_vars(&vm) {
            assert!(grads.get(var.as_tensor()).is_some(), "{name} gets no gradient");
        }
        for lin in [&head.classes, head.depth.as_ref().unwrap()] {
            assert!(grads.get(lin.weight()).is_some(), "a head gets no gradient");
        }
    }

    #[test]
    fn cell_labels_are_each_patchs_class_shares() {
        let class = |name: &str| object_id_class(name).unwrap() as u32;
        // 14 x 14 pixels on a 7 x 7 grid: 2 x 2 pixels a cell.
        let mut labels = vec![0u32; 14 * 14];
        for (y, x) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
            labels[y * 14 + x] = 1; // cell 0: all apple
        }
        labels[2] = 2; // cell 1: one mug pixel of four
        let inst = InstanceMap { width: 14, height: 14, labels, ids: vec![None, Some("Apple|1|0|1".into()), Some("Mug|0|1|0".into())] };
        let cells = cell_labels(&inst, 7);
        assert_eq!(cells.len(), 49);
        assert_eq!(cells[0], vec![(class("Apple"), 1.0)]);
        assert_eq!(cells[1], vec![(0, 0.75), (class("Mug"), 0.25)]);
        assert!(cells[2..].iter().all(|c| c == &vec![(0, 1.0)]));
    }
}
