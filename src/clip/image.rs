//! Hugging Face's `CLIPImageProcessor` resize and crop (openai/clip-vit-base-patch32's config, the PIL backend):
//! the shortest edge to the model's size with PIL's bicubic filter, then a centre crop. The filter is PIL's 8-bit
//! `Resample.c` step for step (support widened by the downscale factor, fixed-point weights, a horizontal then a
//! vertical pass rounded to u8 in between), so the pixels are PIL's to the bit, not an approximation.

use crate::sim::Frame;

/// PIL's fixed-point fraction bits for 8-bit images (two spare bits for negative lobes and overshoot).
const PRECISION_BITS: u32 = 32 - 8 - 2;

/// PIL's bicubic kernel (a = -0.5), support 2.
fn bicubic(x: f64) -> f64 {
    const A: f64 = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * A
    } else {
        0.0
    }
}

/// PIL's `precompute_coeffs` and `normalize_coeffs_8bpc`: per output index, its first input index and weights.
fn coeffs(n_in: usize, n_out: usize) -> Vec<(usize, Vec<i32>)> {
    let scale = n_in as f64 / n_out as f64;
    let filterscale = scale.max(1.0); // downscaling widens the kernel (antialiasing)
    let support = 2.0 * filterscale;
    let ss = 1.0 / filterscale; // PIL multiplies by the reciprocal (not the same bits as dividing)
    (0..n_out)
        .map(|i| {
            let center = (i as f64 + 0.5) * scale;
            // C's (int) casts truncate toward zero, as `as` does
            let lo = ((center - support + 0.5) as i64).max(0) as usize;
            let hi = ((center + support + 0.5) as i64).min(n_in as i64) as usize;
            let mut k: Vec<f64> = (lo..hi).map(|x| bicubic((x as f64 - center + 0.5) * ss)).collect();
            let total = k.iter().fold(0.0, |a, w| a + w);
            if total != 0.0 {
                k.iter_mut().for_each(|w| *w /= total);
            }
            let one = (1i64 << PRECISION_BITS) as f64;
            (lo, k.iter().map(|&w| if w < 0.0 { (-0.5 + w * one) as i32 } else { (0.5 + w * one) as i32 }).collect())
        })
        .collect()
}

/// One 8-bit pass of PIL's resampling over an RGB buffer, along the axis whose neighbours are `step.0` bytes apart
/// in `src` (`step.1` in the output), for `lines` lines `line.0` (`line.1`) bytes apart.
fn resample(src: &[u8], n: (usize, usize), lines: usize, step: (usize, usize), line: (usize, usize)) -> Vec<u8> {
    let mut out = vec![0u8; n.1 * lines * 3];
    for (i, (lo, k)) in coeffs(n.0, n.1).iter().enumerate() {
        for l in 0..lines {
            for c in 0..3 {
                let base = lo * step.0 + l * line.0 + c;
                let acc = k.iter().enumerate().fold(1i32 << (PRECISION_BITS - 1), |acc, (j, &w)| acc + src[base + j * step.0] as i32 * w);
                out[i * step.1 + l * line.1 + c] = (acc >> PRECISION_BITS).clamp(0, 255) as u8;
            }
        }
    }
    out
}

/// A frame as HF's CLIP image processor has it before rescaling: the shortest edge resized to `size` (the other
/// truncated to keep the aspect, as HF's `get_resize_output_image_size`), the centre `size` x `size` cut out
/// (offsets rounded down), channels first, u8.
pub fn resize_crop(f: &Frame, size: usize) -> Vec<u8> {
    let (w, h) = (f.width, f.height);
    let (rw, rh) = if w <= h { (size, size * h / w) } else { (size * w / h, size) };
    let mut rgb = std::borrow::Cow::Borrowed(&f.rgb[..]);
    if rw != w {
        rgb = resample(&rgb, (w, rw), h, (3, 3), (3 * w, 3 * rw)).into();
    }
    if rh != h {
        rgb = resample(&rgb, (h, rh), rw, (3 * rw, 3 * rw), (3, 3)).into();
    }
    let (top, left) = ((rh - size) / 2, (rw - size) / 2);
    let mut out = Vec::with_capacity(3 * size * size);
    for c in 0..3 {
        for y in top..top + size {
            out.extend((left..left + size).map(|x| rgb[(y * rw + x) * 3 + c]));
        }
    }
    out
}
