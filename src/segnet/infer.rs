//! Inference: class probabilities of views and of whole height maps.
//!
//! Inputs are padded at the bottom and right to a multiple of the network's
//! stride (zeros: invalid geometry). Three ways to label a map:
//! - [`label_map_single`]: one pass over the whole map (the reference);
//! - [`label_map_tiled`]: the exact fast method — tiles whose origins sit
//!   at multiples of the stride, each with a halo of at least the
//!   receptive-field radius, equal to one pass (what a map too large for
//!   memory needs);
//! - [`label_map_sliding_window`]: the seed's method, windows of the
//!   network's training size d shifted by o = d - 2r, keeping each window's
//!   centre (and the outer band at the map border). Its offsets are not
//!   multiples of the stride, so pooling phase shifts and it differs
//!   slightly from one pass.
//!
//! Views that share a colour image and differ only in depth (the bench's
//! noise study) compute the RGB branch's first stage once: [`rgb_stem`],
//! then [`predict_with_stem`] per depth image, with [`predict`]'s bits.

use rayon::prelude::*;

use super::file::Model;
use super::nhwc::Activations;
use super::ops::Tensor;
use crate::classes::{NO_LABEL, NUM_CLASSES};

/// An image to label: sRGB pixels and geometry (metres, NaN invalid).
#[derive(Clone, Copy, Debug)]
pub struct Input<'a> {
    /// Width (pixels).
    pub width: usize,
    /// Height (pixels).
    pub height: usize,
    /// sRGB colour per pixel.
    pub rgb: &'a [[u8; 3]],
    /// Depth (views) or height (maps) per pixel, metres, NaN invalid.
    pub geometry: &'a [f32],
}

/// A window [x0, x0 + w) x [y0, y0 + h) of an image.
#[derive(Clone, Copy, Debug)]
struct Window {
    x0: usize,
    y0: usize,
    w: usize,
    h: usize,
}

/// One tile of the tiled method: its core origin, probabilities, window origin.
type TileResult = ((usize, usize), Tensor, (usize, usize));

/// Encodes window `win` of every image into NHWC inputs (zero beyond the
/// image): `rgb` (three channels; None: skipped) and `geo` (the geometry
/// and its validity mask; None: skipped).
fn encode_windows(
    model: &Model,
    imgs: &[Input],
    win: Window,
    rgb: Option<&mut Activations>,
    geo: Option<&mut Activations>,
) {
    let spec = &model.input;
    let depth = spec.geometry == "z_depth_m";
    if let Some(rgb) = rgb {
        // The same arithmetic per byte value, once (not two divisions per
        // channel and pixel).
        let normalised: [f32; 256] =
            std::array::from_fn(|v| (f32::from(v as u8) / 255.0 - spec.rgb_mean) / spec.rgb_std);
        encode_pixels(rgb, imgs, win, 3, |img, i, px| {
            for (v, &byte) in px.iter_mut().zip(&img.rgb[i]) {
                *v = normalised[usize::from(byte)];
            }
        });
    }
    if let Some(geo) = geo {
        encode_pixels(geo, imgs, win, 2, |img, i, px| {
            let g = img.geometry[i];
            let valid = g.is_finite() && (!depth || g > 0.0);
            px[0] = if valid {
                (g - spec.geometry_offset_m) / spec.geometry_scale_m
            } else {
                0.0
            };
            px[1] = if valid { 1.0 } else { 0.0 };
        });
    }
}

/// The first `channels` floats of each interior pixel (x, y) of `out`
/// (batch slot b) from pixel (x0 + x, y0 + y) of image b, by
/// `encode(image, pixel index, floats)`; zeros outside the image and in
/// the padded channels (so `out` may come from `Activations::bordered`).
fn encode_pixels(
    out: &mut Activations,
    imgs: &[Input],
    win: Window,
    channels: usize,
    encode: impl Fn(&Input, usize, &mut [f32]) + Sync,
) {
    let Window { x0, y0, w, h } = win;
    assert_eq!(
        (out.w, out.h, out.n),
        (w, h, imgs.len()),
        "window size, one batch slot per image"
    );
    assert_eq!(out.c, channels, "channels to encode");
    let stride = out.stride;
    out.interior_rows_mut().into_par_iter().for_each(|(b, y, row)| {
        let (img, sy) = (&imgs[b], y0 + y);
        // Every float of the row's pixels, padded channels included, so
        // the activations need only a zero border (`Activations::bordered`):
        // zeros first, in one pass (not a call per pixel), then the
        // channels of each pixel inside the image.
        row[stride..(w + 1) * stride].fill(0.0);
        if sy >= img.height {
            return;
        }
        for x in 0..w.min(img.width.saturating_sub(x0)) {
            let pixel = &mut row[(x + 1) * stride..(x + 1) * stride + channels];
            encode(img, sy * img.width + x0 + x, pixel);
        }
    });
}

fn round_up(v: usize, m: usize) -> usize {
    v.div_ceil(m) * m
}

/// Probabilities (C, H, W) of a window of the image whose size is a
/// multiple of the stride (positions outside the image are zero input).
fn window_probs(model: &Model, img: &Input, x0: usize, y0: usize, w: usize, h: usize) -> Tensor {
    let mut rgb = Activations::bordered(1, 3, h, w);
    let mut geo = Activations::bordered(1, 2, h, w);
    encode_windows(
        model,
        std::slice::from_ref(img),
        Window { x0, y0, w, h },
        Some(&mut rgb),
        Some(&mut geo),
    );
    model.network.probabilities(&rgb, &geo)
}

/// Class probabilities (C, H, W), flattened, of one image in one pass.
pub fn predict(model: &Model, img: &Input) -> Vec<f32> {
    predict_batch(model, &[*img]).pop().expect("one result")
}

/// Several images of equal size in one forward pass (batch inference).
pub fn predict_batch(model: &Model, imgs: &[Input]) -> Vec<Vec<f32>> {
    if imgs.is_empty() {
        return Vec::new();
    }
    let (w, h) = (imgs[0].width, imgs[0].height);
    assert!(
        imgs.iter().all(|i| i.width == w && i.height == h),
        "batch images must share a size"
    );
    let (pw, ph) = padded_size(model, w, h);
    let n = imgs.len();
    let mut rgb = Activations::bordered(n, 3, ph, pw);
    let mut geo = Activations::bordered(n, 2, ph, pw);
    encode_windows(model, imgs, whole(pw, ph), Some(&mut rgb), Some(&mut geo));
    model.network.infer_nhwc_owned(rgb, geo).softmax_cropped(w, h)
}

/// A view's size padded to a multiple of the network's stride.
fn padded_size(model: &Model, w: usize, h: usize) -> (usize, usize) {
    let s = model.network.arch.stride();
    (round_up(w, s), round_up(h, s))
}

/// The window of a whole padded input.
fn whole(pw: usize, ph: usize) -> Window {
    Window {
        x0: 0,
        y0: 0,
        w: pw,
        h: ph,
    }
}

/// The view network's RGB branch up to the depth branch's first sum, for
/// one colour image: views that share it and differ only in depth (the
/// bench's noise study) compute it once ([`predict_with_stem`]).
pub struct RgbStem {
    width: usize,
    height: usize,
    features: Activations,
}

/// The [`RgbStem`] of a `width` x `height` colour image.
pub fn rgb_stem(model: &Model, width: usize, height: usize, rgb: &[[u8; 3]]) -> RgbStem {
    let (pw, ph) = padded_size(model, width, height);
    let mut encoded = Activations::bordered(1, 3, ph, pw);
    let img = Input {
        width,
        height,
        rgb,
        geometry: &[],
    };
    encode_windows(model, &[img], whole(pw, ph), Some(&mut encoded), None);
    RgbStem {
        width,
        height,
        features: model.network.rgb_stem_nhwc(&encoded),
    }
}

/// [`predict`] of the stem's colour image with `geometry`: the same bits,
/// without recomputing the stem.
pub fn predict_with_stem(model: &Model, stem: &RgbStem, geometry: &[f32]) -> Vec<f32> {
    let (w, h) = (stem.width, stem.height);
    assert_eq!(geometry.len(), w * h, "geometry size");
    let (pw, ph) = padded_size(model, w, h);
    let mut geo = Activations::bordered(1, 2, ph, pw);
    let img = Input {
        width: w,
        height: h,
        rgb: &[],
        geometry,
    };
    encode_windows(model, &[img], whole(pw, ph), None, Some(&mut geo));
    let logits = model.network.infer_nhwc_with_stem(&stem.features, geo);
    logits.softmax_cropped(w, h).pop().expect("one image")
}

/// One pass over the whole map.
pub fn label_map_single(model: &Model, map: &Input) -> Vec<f32> {
    predict(model, map)
}

/// Copies window probabilities `probs` (C, wh, ww) at window origin
/// (x0, y0) into `out` (C, H, W) for output pixels [kx0, kx1) x [ky0, ky1).
#[allow(clippy::too_many_arguments)]
fn paste(
    out: &mut [f32],
    img_w: usize,
    img_h: usize,
    probs: &Tensor,
    x0: usize,
    y0: usize,
    keep: (usize, usize, usize, usize),
) {
    let (kx0, kx1, ky0, ky1) = keep;
    let (ww, wh) = (probs.w, probs.h);
    for c in 0..NUM_CLASSES {
        for y in ky0..ky1 {
            let src = (c * wh + (y - y0)) * ww + (kx0 - x0);
            let dst = (c * img_h + y) * img_w + kx0;
            out[dst..dst + (kx1 - kx0)].copy_from_slice(&probs.data[src..src + (kx1 - kx0)]);
        }
    }
}

/// The exact tiled method: cores of `core` pixels (rounded to the stride)
/// with a halo of the receptive-field radius (rounded up to the stride).
pub fn label_map_tiled(model: &Model, map: &Input, core: usize) -> Vec<f32> {
    let s = model.network.arch.stride();
    let core = round_up(core.max(s), s);
    let halo = round_up(model.network.arch.receptive_radius(), s);
    let (w, h) = (map.width, map.height);
    let (pw, ph) = (round_up(w, s), round_up(h, s));
    let origins: Vec<(usize, usize)> = (0..ph)
        .step_by(core)
        .flat_map(|y| (0..pw).step_by(core).map(move |x| (x, y)))
        .collect();
    let tiles: Vec<TileResult> = origins
        .par_iter()
        .map(|&(cx, cy)| {
            let (x0, y0) = (cx.saturating_sub(halo), cy.saturating_sub(halo));
            let (x1, y1) = ((cx + core + halo).min(pw), (cy + core + halo).min(ph));
            ((cx, cy), window_probs(model, map, x0, y0, x1 - x0, y1 - y0), (x0, y0))
        })
        .collect();
    let mut out = vec![0.0f32; NUM_CLASSES * w * h];
    for ((cx, cy), probs, (x0, y0)) in &tiles {
        let keep = (*cx, (cx + core).min(w), *cy, (cy + core).min(h));
        if keep.0 < keep.1 && keep.2 < keep.3 {
            paste(&mut out, w, h, probs, *x0, *y0, keep);
        }
    }
    out
}

/// Window start positions along one axis for the seed's sliding window.
fn sliding_starts(len: usize, d: usize, o: usize) -> Vec<usize> {
    if len <= d {
        return vec![0];
    }
    let mut v: Vec<usize> = (0..).map(|k| k * o).take_while(|&x| x + d < len).collect();
    v.push(len - d);
    v.dedup();
    v
}

/// Kept output range of window `i` of `starts` (its centre, plus the outer
/// band at the borders), so the kept ranges tile [0, len).
fn kept(starts: &[usize], i: usize, d: usize, r: usize, len: usize) -> (usize, usize) {
    let lo = if i == 0 { 0 } else { kept(starts, i - 1, d, r, len).1 };
    let hi = if i + 1 == starts.len() {
        len
    } else {
        (starts[i] + d - r).min(len)
    };
    (lo, hi.max(lo))
}

/// The seed's sliding window: windows of `size` = [width, height] shifted
/// by size - 2r.
pub fn label_map_sliding_window(model: &Model, map: &Input, size: [usize; 2]) -> Vec<f32> {
    let r = model.network.arch.receptive_radius();
    let [dw, dh] = size;
    assert!(
        dw > 2 * r && dh > 2 * r,
        "the window must exceed twice the receptive-field radius"
    );
    let (w, h) = (map.width, map.height);
    let xs = sliding_starts(w, dw, dw - 2 * r);
    let ys = sliding_starts(h, dh, dh - 2 * r);
    let windows: Vec<(usize, usize)> = (0..ys.len()).flat_map(|j| (0..xs.len()).map(move |i| (i, j))).collect();
    let probs: Vec<Tensor> = windows
        .par_iter()
        .map(|&(i, j)| window_probs(model, map, xs[i], ys[j], dw, dh))
        .collect();
    let mut out = vec![0.0f32; NUM_CLASSES * w * h];
    for (&(i, j), p) in windows.iter().zip(&probs) {
        let (kx0, kx1) = kept(&xs, i, dw, r, w);
        let (ky0, ky1) = kept(&ys, j, dh, r, h);
        if kx0 < kx1 && ky0 < ky1 {
            paste(&mut out, w, h, p, xs[i], ys[j], (kx0, kx1, ky0, ky1));
        }
    }
    out
}

/// Number of windows and pixels the sliding window processes.
pub fn sliding_window_cost(model: &Model, w: usize, h: usize, size: [usize; 2]) -> (usize, usize) {
    let r = model.network.arch.receptive_radius();
    let xs = sliding_starts(w, size[0], size[0] - 2 * r);
    let ys = sliding_starts(h, size[1], size[1] - 2 * r);
    (xs.len() * ys.len(), xs.len() * ys.len() * size[0] * size[1])
}

/// Arg-max labels of (C, H, W) probabilities; NaN (unobserved) -> 255.
pub fn labels_of(probs: &[f32], hw: usize) -> Vec<u8> {
    (0..hw)
        .map(|i| {
            if probs[i].is_nan() {
                return NO_LABEL;
            }
            let mut best = 0;
            for c in 1..NUM_CLASSES {
                if probs[c * hw + i] > probs[best * hw + i] {
                    best = c;
                }
            }
            best as u8
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sliding_window_keeps_tile_the_axis() {
        for (len, d, r) in [
            (1025usize, 320usize, 48usize),
            (1025, 240, 48),
            (300, 320, 48),
            (700, 240, 30),
        ] {
            let starts = sliding_starts(len, d, d - 2 * r);
            let mut covered = 0;
            for i in 0..starts.len() {
                let (lo, hi) = kept(&starts, i, d, r, len);
                assert_eq!(lo, covered, "gap before window {i}");
                assert!(hi >= lo && hi <= starts[i] + d.min(len));
                // Kept pixels have the full radius of context, except at the borders.
                if i > 0 && hi > lo {
                    assert!(lo >= starts[i] + r || starts[i] == 0);
                }
                covered = hi;
            }
            assert_eq!(covered, len);
        }
    }
}
