//! sim_bridge._native: the hot loops of sim_bridge/render.py in Rust (room shell, visibility, hit tests,
//! shading, patterns, z-buffer), giving the numpy reference's pictures bit for bit. render.py stays the
//! one description of the algorithm and the fallback; this module only takes over its inner loops:
//! `room`, `visible`, `draw` and `unpack` mirror Renderer._room, _visible, _draw_all and _unpack;
//! `compose` is Renderer._render's copy of the static layer, movable boxes drawn over it and conversion
//! to the outputs; `paint` and `overlay` are render.paint and render.overlay. Built by maturin: `pip install ./sim_bridge` (see sim_bridge/pyproject.toml).

mod field;
mod num;
mod prim;
mod room;
mod visible;

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
            PyReadwriteArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use prim::{Ids, Img, Layer, ROW};
use room::{Bounds, Dirs};

fn bad(msg: String) -> PyErr {
    PyValueError::new_err(msg)
}

fn slice<'a, T: numpy::Element, D: numpy::ndarray::Dimension>(a: &'a numpy::PyReadonlyArray<'_, T, D>, name: &str) -> PyResult<&'a [T]> {
    a.as_slice().map_err(|_| bad(format!("{name}: expected a C-contiguous array")))
}

/// Ray directions (dx, dy, dz; each (H, 1), (1, W) or (H, W) float32) of an H x W image.
fn dirs<'a>(d: [&'a PyReadonlyArray2<'_, f32>; 3], h: usize, w: usize) -> PyResult<Dirs<'a>> {
    let mut shape = [[0usize; 2]; 3];
    let mut data: [&[f32]; 3] = [&[], &[], &[]];
    for k in 0..3 {
        let s = d[k].shape();
        if !((s[0] == h || s[0] == 1) && (s[1] == w || s[1] == 1)) {
            return Err(bad(format!("ray direction {k}: shape {s:?} does not broadcast to ({h}, {w})")));
        }
        shape[k] = [s[0], s[1]];
        data[k] = slice(d[k], "ray directions")?;
    }
    Ok(Dirs { d: data, shape, h, w })
}

/// Renderer._room: fill img (uint32 packed colours), ids (int16, -1) and zbuf (float32 z-depth), each (H, W).
#[pyfunction(name = "room")]
#[allow(clippy::too_many_arguments)]
fn py_room(dx: PyReadonlyArray2<f32>, dy: PyReadonlyArray2<f32>, dz: PyReadonlyArray2<f32>, o: [f64; 3],
        bounds: [f64; 6], kind: i64, lut: PyReadonlyArray1<u32>, mut img: PyReadwriteArray2<u32>,
        mut ids: PyReadwriteArray2<i16>, mut zbuf: PyReadwriteArray2<f32>) -> PyResult<()> {
    let [h, w] = [img.shape()[0], img.shape()[1]];
    if ids.shape() != [h, w] || zbuf.shape() != [h, w] {
        return Err(bad(format!("room: img, ids, zbuf shapes differ ({:?}, {:?}, {:?})", img.shape(), ids.shape(), zbuf.shape())));
    }
    let lut = slice(&lut, "room lut")?;
    if lut.len() < 8 {
        return Err(bad(format!("room: lut has {} colours, expected 8", lut.len())));
    }
    let dirs = dirs([&dx, &dy, &dz], h, w)?;
    let [x0, x1, z0, z1, y0, y1] = bounds;
    let (img, ids, zbuf) = (mut_slice(&mut img)?, mut_slice(&mut ids)?, mut_slice(&mut zbuf)?);
    room::draw(&dirs, o, &Bounds { x0, x1, z0, z1, y0, y1 }, kind, lut, img, ids, zbuf);
    Ok(())
}

fn mut_slice<'a, T: numpy::Element, D: numpy::ndarray::Dimension>(a: &'a mut numpy::PyReadwriteArray<'_, T, D>) -> PyResult<&'a mut [T]> {
    a.as_slice_mut().map_err(|_| bad("output: expected a C-contiguous array".into()))
}

/// order, rects (K, 4) r0 r1 c0 c1, near.
type Visible<'py> = (Bound<'py, PyArray1<i64>>, Bound<'py, PyArray2<i64>>, Bound<'py, PyArray1<f64>>);

/// Renderer._visible: (order, rects (K, 4) r0 r1 c0 c1, near) of the primitive rows reaching the image.
#[pyfunction(name = "visible")]
#[allow(clippy::too_many_arguments)]
fn py_visible<'py>(py: Python<'py>, table: PyReadonlyArray2<f64>, o: [f64; 3], right: [f64; 3], up: [f64; 3],
                fwd: [f64; 3], tu: f64, tv: f64, width: usize, height: usize)
                -> PyResult<Visible<'py>> {
    let t = table_slice(&table)?;
    let cam = visible::Camera { o, axes: [right, up, fwd], tu, tv, w: width, h: height };
    let (order, rects, near) = visible::visible(t, &cam);
    let k = order.len();
    let rects = Array2::from_shape_vec((k, 4), rects.concat()).expect("k x 4");
    Ok((PyArray1::from_vec(py, order), rects.into_pyarray(py), PyArray1::from_vec(py, near)))
}

fn table_slice<'a>(table: &'a PyReadonlyArray2<'_, f64>) -> PyResult<&'a [f64]> {
    if table.shape()[1] != ROW {
        return Err(bad(format!("primitive table: {} columns, expected {ROW} (render.py's _Prim.row)", table.shape()[1])));
    }
    slice(table, "primitive table")
}

/// Renderer._draw_all: draw rows table[order[k]] over rects[k] nearest first into a layer: img (packed
/// (H, W) uint32), ids (int16) and zbuf (float32), in place.
#[pyfunction(name = "draw")]
#[allow(clippy::too_many_arguments)]
fn py_draw(table: PyReadonlyArray2<f64>, order: PyReadonlyArray1<i64>, rects: PyReadonlyArray2<i64>,
        near: PyReadonlyArray1<f64>, dx: PyReadonlyArray2<f32>, dy: PyReadonlyArray2<f32>, dz: PyReadonlyArray2<f32>,
        o: [f64; 3], mut img: PyReadwriteArray2<u32>, mut ids: PyReadwriteArray2<i16>, mut zbuf: PyReadwriteArray2<f32>)
        -> PyResult<()> {
    let [h, w] = [zbuf.shape()[0], zbuf.shape()[1]];
    if ids.shape() != [h, w] || img.shape() != [h, w] {
        return Err(bad(format!("draw: img {:?}, ids {:?}, zbuf {:?} differ", img.shape(), ids.shape(), zbuf.shape())));
    }
    let t = table_slice(&table)?;
    let (order, rects, near) = (slice(&order, "order")?, slice(&rects, "rects")?, slice(&near, "near")?);
    let dirs = dirs([&dx, &dy, &dz], h, w)?;
    let mut layer = Layer { img: Img::Packed(mut_slice(&mut img)?), ids: Ids::I16(mut_slice(&mut ids)?), zbuf: mut_slice(&mut zbuf)?, w };
    draw_all(t, order, rects, near, &dirs, o, &mut layer)
}

/// Draw rows table[order[k]] over rects[k] into `layer`, checking every entry first.
#[allow(clippy::too_many_arguments)]
fn draw_all(t: &[f64], order: &[i64], rects: &[i64], near: &[f64], dirs: &Dirs, o: [f64; 3], layer: &mut Layer) -> PyResult<()> {
    if rects.len() != 4 * order.len() || near.len() != order.len() {
        return Err(bad("draw: order, rects and near differ in length".into()));
    }
    let (n, h, w) = (t.len() / ROW, dirs.h, dirs.w);
    for (k, &idx) in order.iter().enumerate() {
        let r = &rects[4 * k..4 * k + 4];
        if idx < 0 || idx as usize >= n || r[0] < 0 || r[1] as usize > h || r[2] < 0 || r[3] as usize > w || r[0] >= r[1] || r[2] >= r[3] {
            return Err(bad(format!("draw: entry {k} (row {idx}, rect {r:?}) is outside the table or the image")));
        }
        let row = &t[idx as usize * ROW..(idx as usize + 1) * ROW];
        prim::draw(row, [r[0] as usize, r[1] as usize, r[2] as usize, r[3] as usize], near[k], dirs, o, layer);
    }
    Ok(())
}

/// A finished frame (Renderer._render): the static layer (packed colours, int16 ids, z-depth) with the
/// rows table[order[k]] drawn over it, as new (H, W, 3) uint8 RGB, (H, W) int32 ids, (H, W) float32
/// depth; the layer is left as it is. One pass per output instead of copies and conversions.
#[pyfunction(name = "compose")]
#[allow(clippy::too_many_arguments)]
fn py_compose<'py>(py: Python<'py>, img: PyReadonlyArray2<u32>, ids: PyReadonlyArray2<i16>, zbuf: PyReadonlyArray2<f32>,
                   table: PyReadonlyArray2<f64>, order: PyReadonlyArray1<i64>, rects: PyReadonlyArray2<i64>,
                   near: PyReadonlyArray1<f64>, dx: PyReadonlyArray2<f32>, dy: PyReadonlyArray2<f32>,
                   dz: PyReadonlyArray2<f32>, o: [f64; 3]) -> PyResult<Frame<'py>> {
    let [h, w] = [zbuf.shape()[0], zbuf.shape()[1]];
    if img.shape() != [h, w] || ids.shape() != [h, w] {
        return Err(bad(format!("compose: img {:?}, ids {:?}, zbuf {:?} differ", img.shape(), ids.shape(), zbuf.shape())));
    }
    let (img, ids, z) = (slice(&img, "compose img")?, slice(&ids, "compose ids")?, slice(&zbuf, "compose zbuf")?);
    let mut rgb = rgb(h, w, |k| img[k]).into_raw_vec_and_offset().0;
    let mut ids32: Vec<i32> = ids.iter().map(|&i| i32::from(i)).collect();
    let mut depth = z.to_vec();
    let dirs = dirs([&dx, &dy, &dz], h, w)?;
    let mut layer = Layer { img: Img::Rgb(&mut rgb), ids: Ids::I32(&mut ids32), zbuf: &mut depth, w };
    let t = table_slice(&table)?;
    draw_all(t, slice(&order, "order")?, slice(&rects, "rects")?, slice(&near, "near")?, &dirs, o, &mut layer)?;
    let rgb = numpy::ndarray::Array3::from_shape_vec((h, w, 3), rgb).expect("h x w x 3");
    let ids32 = Array2::from_shape_vec((h, w), ids32).expect("h x w");
    let depth = Array2::from_shape_vec((h, w), depth).expect("h x w");
    Ok((rgb.into_pyarray(py), ids32.into_pyarray(py), depth.into_pyarray(py)))
}

/// render.overlay: `instance` with `over`'s ids drawn on it where over >= 0, except over an object
/// (owner[id]; owner[-1] for instance -1, the room, never erased) that over would cover entirely.
#[pyfunction(name = "overlay")]
fn py_overlay<'py>(py: Python<'py>, instance: PyReadonlyArray2<i32>, over: PyReadonlyArray2<i32>, owner: PyReadonlyArray1<i64>)
                   -> PyResult<Bound<'py, PyArray2<i32>>> {
    let [h, w] = [instance.shape()[0], instance.shape()[1]];
    if over.shape() != [h, w] {
        return Err(bad(format!("overlay: instance {:?} and over {:?} differ", instance.shape(), over.shape())));
    }
    let (inst, over, owner) = (slice(&instance, "overlay instance")?, slice(&over, "overlay over")?, slice(&owner, "overlay owner")?);
    let n = owner.len() as i64;
    if owner.iter().any(|&o| o < 0 || o >= n) || inst.iter().any(|&i| i < -1 || i64::from(i) >= n - 1) {
        return Err(bad(format!("overlay: an id outside the {} rows, or an owner outside 0..{n}", n - 1)));
    }
    // owner of a pixel: instance -1 is owner's last entry, as numpy's negative index
    let of = |i: i32| owner[if i < 0 { (n - 1) as usize } else { i as usize }] as usize;
    let (mut total, mut covered) = (vec![0usize; n as usize], vec![0usize; n as usize]);
    for (&i, &o) in inst.iter().zip(over) {
        let k = of(i);
        total[k] += 1;
        covered[k] += usize::from(o >= 0);
    }
    let room = owner[(n - 1) as usize] as usize;
    let erased: Vec<bool> = (0..n as usize).map(|k| k != room && covered[k] == total[k]).collect();
    let out: Vec<i32> = inst.iter().zip(over).map(|(&i, &o)| if o >= 0 && !erased[of(i)] { o } else { i }).collect();
    Ok(Array2::from_shape_vec((h, w), out).expect("h x w").into_pyarray(py))
}

/// rgb, ids, depth of a finished frame.
type Frame<'py> = (Bound<'py, PyArray3<u8>>, Bound<'py, PyArray2<i32>>, Bound<'py, PyArray2<f32>>);

/// Renderer._unpack: packed (H, W) uint32 colours -> (H, W, 3) uint8.
#[pyfunction(name = "unpack")]
fn py_unpack<'py>(py: Python<'py>, img: PyReadonlyArray2<u32>) -> PyResult<Bound<'py, PyArray3<u8>>> {
    let [h, w] = [img.shape()[0], img.shape()[1]];
    let src = slice(&img, "unpack")?;
    Ok(rgb(h, w, |k| src[k]).into_pyarray(py))
}

/// render.paint: lut[ids] as (H, W, 3) uint8 for int16 or int32 ids, -1 taking lut's last entry.
#[pyfunction(name = "paint")]
fn py_paint<'py>(py: Python<'py>, ids: &Bound<'py, PyAny>, lut: PyReadonlyArray1<u32>) -> PyResult<Bound<'py, PyArray3<u8>>> {
    let lut = slice(&lut, "paint lut")?;
    let n = lut.len() as i64;
    fn paint_with<T: Copy + Into<i64> + numpy::Element>(a: &PyReadonlyArray2<T>, lut: &[u32], n: i64) -> PyResult<numpy::ndarray::Array3<u8>> {
        let ids = slice(a, "paint ids")?;
        let (lo, hi) = ids.iter().fold((0i64, 0i64), |(lo, hi), &i| (lo.min(i.into()), hi.max(i.into())));
        if lo < -n || hi >= n {
            return Err(bad(format!("paint: ids {lo}..={hi} outside the {n} colours")));
        }
        let twice: Vec<u32> = lut.iter().chain(lut).copied().collect(); // twice[i + n] = lut[i], i in -n..n
        Ok(rgb(a.shape()[0], a.shape()[1], |k| twice[(ids[k].into() + n) as usize]))
    }
    let out = if let Ok(a) = ids.cast::<PyArray2<i32>>() {
        paint_with(&a.readonly(), lut, n)?
    } else {
        paint_with(&ids.extract::<PyReadonlyArray2<i16>>()?, lut, n)?
    };
    Ok(out.into_pyarray(py))
}

/// (H, W, 3) uint8 from packed colours colour(k), k = row-major pixel index.
fn rgb(h: usize, w: usize, colour: impl Fn(usize) -> u32) -> numpy::ndarray::Array3<u8> {
    let n = h * w;
    let mut out = vec![0u8; 3 * n + 1]; // 4-byte stores, each pixel's spare byte overwritten by the next
    for k in 0..n {
        out[3 * k..3 * k + 4].copy_from_slice(&colour(k).to_le_bytes());
    }
    out.truncate(3 * n);
    numpy::ndarray::Array3::from_shape_vec((h, w, 3), out).expect("h x w x 3")
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(py_room, m)?)?;
    m.add_function(wrap_pyfunction!(py_visible, m)?)?;
    m.add_function(wrap_pyfunction!(py_draw, m)?)?;
    m.add_function(wrap_pyfunction!(py_compose, m)?)?;
    m.add_function(wrap_pyfunction!(py_unpack, m)?)?;
    m.add_function(wrap_pyfunction!(py_paint, m)?)?;
    m.add_function(wrap_pyfunction!(py_overlay, m)?)?;
    Ok(())
}
