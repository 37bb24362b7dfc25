//! Training data: views or map crops of a `viewmap generate` dataset,
//! normalised into network inputs, augmented, batched by a background
//! loader thread.
//!
//! Views get horizontal flips and a small colour jitter, and optionally a
//! zoom-in ([`zoom_in`]); map crops only flips and 180-degree rotations (of
//! inputs and labels together), since the map's canonical orientation and
//! scale are the point of the map-based method.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};

use super::ops::Tensor;
pub use super::record::HardExampleScore;
use super::record::{InputSpec, Task};
use crate::dataset::manifest::Manifest;
use crate::error::{Error, Result};
use crate::io::{IoError, exr, json, png};
use crate::random::Rng;
use crate::scene::DepthSensor;

/// One labelled sample, decoded.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    /// Width (pixels).
    pub width: usize,
    /// Height (pixels).
    pub height: usize,
    /// sRGB colour per pixel.
    pub rgb: Vec<[u8; 3]>,
    /// Depth (views) or height (crops) in metres, NaN invalid.
    pub geometry: Vec<f32>,
    /// Class id per pixel (255 unlabelled).
    pub labels: Vec<u8>,
}

/// Where a split's samples are.
#[derive(Clone, Debug)]
pub struct SampleIndex {
    /// Views or crops.
    pub task: Task,
    /// The dataset folder.
    pub root: PathBuf,
    /// Path stems of the samples (`root/split/NNNNNN/views|crops/NNNNNN`).
    pub items: Vec<PathBuf>,
    /// How many scenes the items come from.
    pub scenes: usize,
    /// The dataset's configuration hash (from its manifest).
    pub dataset_config_hash: String,
    /// Labelled-pixel class frequencies of the split (from the manifest).
    pub class_frequencies: [f64; 4],
    /// The depth sensor that measured the views' depth (from the manifest's
    /// `[render] depth_sensor`; `ideal`: exact depth).
    pub depth_sensor: DepthSensor,
}

impl SampleIndex {
    /// The samples of `split` in `dir`'s manifest.json.
    pub fn open(dir: &Path, split: &str, task: Task) -> Result<SampleIndex> {
        let path = dir.join("manifest.json");
        let manifest: Manifest = json::read(&path)?;
        let entry = manifest
            .splits
            .get(split)
            .ok_or_else(|| Error::Usage(format!("{}: the dataset has no '{split}' split", path.display())))?;
        let kind = match task {
            Task::View => "views",
            Task::Map => "crops",
        };
        let mut items = Vec::new();
        for scene in &entry.scenes {
            let count = if task == Task::View { scene.views } else { scene.crops };
            for i in 0..count {
                items.push(dir.join(&scene.name).join(kind).join(format!("{i:06}")));
            }
        }
        if items.is_empty() {
            return Err(Error::Usage(format!(
                "{}: split '{split}' has no {kind}",
                path.display()
            )));
        }
        let f = if task == Task::View {
            entry.class_frequencies.views
        } else {
            entry.class_frequencies.crops
        };
        Ok(SampleIndex {
            task,
            root: dir.to_path_buf(),
            items,
            scenes: entry.scenes.len(),
            dataset_config_hash: manifest.config_hash,
            class_frequencies: f,
            depth_sensor: manifest.config.render.depth_sensor,
        })
    }

    /// Reads sample `i` (`stem_{rgb.png, depth.exr|height.exr, labels.png}`).
    pub fn load(&self, i: usize) -> std::result::Result<Sample, IoError> {
        let stem = &self.items[i];
        let p = |suffix: &str| PathBuf::from(format!("{}_{suffix}", stem.display()));
        let (w, h, rgb) = png::read_rgb8(&p("rgb.png"))?;
        // A view's depth is what the camera delivers: the depth sensor's
        // measurement where the dataset has one (`NNNNNN_depth_sensor.exr`,
        // as `dataset::scene_folder::read_view` reads it), else the exact
        // depth. Crops are fused from that same depth when they are fused.
        let geo_path = match self.task {
            Task::View if p("depth_sensor.exr").exists() => p("depth_sensor.exr"),
            Task::View => p("depth.exr"),
            Task::Map => p("height.exr"),
        };
        let (gw, gh, geometry) = exr::read_y(&geo_path)?;
        let lab_path = p("labels.png");
        let (lw, lh, labels) = png::read_gray8(&lab_path)?;
        if (gw, gh) != (w, h) || (lw, lh) != (w, h) {
            return Err(IoError::new(
                &geo_path,
                format!("sizes differ from the RGB image's {w}x{h}"),
            ));
        }
        Ok(Sample {
            width: w as usize,
            height: h as usize,
            rgb,
            geometry,
            labels,
        })
    }
}

/// Network inputs of a batch: RGB (N, 3, H, W), geometry + mask (N, 2, H, W).
pub struct Batch {
    /// RGB, normalised (N, 3, H, W).
    pub rgb: Tensor,
    /// Geometry and validity mask (N, 2, H, W).
    pub geometry: Tensor,
    /// Class ids (N, H, W).
    pub labels: Vec<u8>,
}

/// Writes one sample into position `b` of a batch (sizes must match).
pub fn encode_into(sample: &Sample, spec: &InputSpec, batch: &mut Batch, b: usize) {
    let hw = sample.width * sample.height;
    let rgb = &mut batch.rgb.data[b * 3 * hw..(b + 1) * 3 * hw];
    for (i, px) in sample.rgb.iter().enumerate() {
        for c in 0..3 {
            rgb[c * hw + i] = (f32::from(px[c]) / 255.0 - spec.rgb_mean) / spec.rgb_std;
        }
    }
    let geo = &mut batch.geometry.data[b * 2 * hw..(b + 1) * 2 * hw];
    for (i, &g) in sample.geometry.iter().enumerate() {
        let valid = g.is_finite() && (spec.geometry != "z_depth_m" || g > 0.0);
        geo[i] = if valid {
            (g - spec.geometry_offset_m) / spec.geometry_scale_m
        } else {
            0.0
        };
        geo[hw + i] = if valid { 1.0 } else { 0.0 };
    }
    batch.labels[b * hw..(b + 1) * hw].copy_from_slice(&sample.labels);
}

impl Batch {
    /// A batch of `n` samples of `h` x `w`, zeroed.
    pub fn new(n: usize, h: usize, w: usize) -> Batch {
        Batch {
            rgb: Tensor::zeros(n, 3, h, w),
            geometry: Tensor::zeros(n, 2, h, w),
            labels: vec![crate::classes::NO_LABEL; n * h * w],
        }
    }
}

/// Adds zero-mean Gaussian noise of `sigma_m` to every valid geometry
/// pixel, a deviate drawn for every pixel (as `fusion::noise` perturbs the
/// bench's depth); a view's depth stays at least 0.1 mm, as there.
pub fn add_geometry_noise(sample: &mut Sample, task: Task, sigma_m: f32, rng: &mut Rng) {
    for g in &mut sample.geometry {
        let n = rng.normal() as f32 * sigma_m;
        if g.is_finite() {
            *g += n;
            if task == Task::View {
                *g = g.max(1e-4);
            }
        }
    }
}

/// Augments a sample in place.
pub fn augment(sample: &mut Sample, task: Task, rng: &mut Rng) {
    let (w, h) = (sample.width, sample.height);
    let flip_h = rng.chance(0.5);
    let flip_v = task == Task::Map && rng.chance(0.5);
    if flip_h || flip_v {
        let map = |i: usize| {
            let (y, x) = (i / w, i % w);
            let y = if flip_v { h - 1 - y } else { y };
            let x = if flip_h { w - 1 - x } else { x };
            y * w + x
        };
        let perm: Vec<usize> = (0..w * h).map(map).collect();
        sample.rgb = perm.iter().map(|&j| sample.rgb[j]).collect();
        sample.geometry = perm.iter().map(|&j| sample.geometry[j]).collect();
        sample.labels = perm.iter().map(|&j| sample.labels[j]).collect();
    }
    if task == Task::View {
        // Colour jitter: brightness and contrast within 10 %.
        let gain = rng.uniform_f32(0.9, 1.1);
        let contrast = rng.uniform_f32(0.9, 1.1);
        for px in &mut sample.rgb {
            for c in px.iter_mut() {
                let v = ((f32::from(*c) - 128.0) * contrast + 128.0) * gain;
                *c = v.round().clamp(0.0, 255.0) as u8;
            }
        }
    }
}

/// Zoom-in augmentation for views: the window of 1/`scale` of the sample's
/// size at a random place, resampled to the full size, with the depth
/// divided by `scale` — roughly the view from `scale` times closer. An
/// object then covers `scale`² as many pixels at 1/`scale` of the depth, so
/// the size that pixels and depth imply together is kept (zooming without
/// the depth change would make a remote look like a larger object). RGB
/// is resampled bilinearly; depth and labels nearest, so that no depths
/// or classes are blended across edges (invalid depth stays invalid).
pub fn zoom_in(sample: &Sample, scale: f32, rng: &mut Rng) -> Sample {
    let (w, h) = (sample.width as f32, sample.height as f32);
    let x0 = rng.uniform_f32(0.0, w - w / scale);
    let y0 = rng.uniform_f32(0.0, h - h / scale);
    zoom_window(sample, scale, [x0, y0])
}

/// [`zoom_in`] with the window's top-left corner `origin` (pixels): output
/// pixel centre (x + ½, y + ½) samples the input at origin + (x + ½) / scale.
pub fn zoom_window(sample: &Sample, scale: f32, origin: [f32; 2]) -> Sample {
    let (w, h) = (sample.width, sample.height);
    let src = |o: f32, i: usize| o + (i as f32 + 0.5) / scale;
    let nearest = |v: f32, n: usize| (v.max(0.0) as usize).min(n - 1);
    // Bilinear: the two neighbours of v - ½ and the weight of the second.
    let linear = |v: f32, n: usize| {
        let f = (v - 0.5).clamp(0.0, (n - 1) as f32);
        let i = f as usize;
        (i, (i + 1).min(n - 1), f - i as f32)
    };
    let n = w * h;
    let (mut rgb, mut geometry, mut labels) = (Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n));
    for y in 0..h {
        let sy = src(origin[1], y);
        let ny = nearest(sy, h);
        let (y1, y2, ty) = linear(sy, h);
        for x in 0..w {
            let sx = src(origin[0], x);
            let j = ny * w + nearest(sx, w);
            geometry.push(sample.geometry[j] / scale);
            labels.push(sample.labels[j]);
            let (x1, x2, tx) = linear(sx, w);
            let px = |yy: usize, xx: usize| sample.rgb[yy * w + xx];
            let (a, b, c, d) = (px(y1, x1), px(y1, x2), px(y2, x1), px(y2, x2));
            let mut out = [0u8; 3];
            for k in 0..3 {
                let top = f32::from(a[k]) * (1.0 - tx) + f32::from(b[k]) * tx;
                let bottom = f32::from(c[k]) * (1.0 - tx) + f32::from(d[k]) * tx;
                out[k] = (top * (1.0 - ty) + bottom * ty).round().clamp(0.0, 255.0) as u8;
            }
            rgb.push(out);
        }
    }
    Sample {
        width: w,
        height: h,
        rgb,
        geometry,
        labels,
    }
}

/// A random window of a sample (for training on crops of the samples).
pub fn random_window(sample: &Sample, size: [usize; 2], rng: &mut Rng) -> Sample {
    let [cw, ch] = size;
    let (w, h) = (sample.width, sample.height);
    if cw >= w && ch >= h {
        return sample.clone();
    }
    let (cw, ch) = (cw.min(w), ch.min(h));
    let x0 = rng.below((w - cw + 1) as u64) as usize;
    let y0 = rng.below((h - ch + 1) as u64) as usize;
    fn pick<T: Copy>(v: &[T], w: usize, x0: usize, y0: usize, cw: usize, ch: usize) -> Vec<T> {
        (y0..y0 + ch)
            .flat_map(|y| v[y * w + x0..y * w + x0 + cw].iter().copied())
            .collect()
    }
    Sample {
        width: cw,
        height: ch,
        rgb: pick(&sample.rgb, w, x0, y0, cw, ch),
        geometry: pick(&sample.geometry, w, x0, y0, cw, ch),
        labels: pick(&sample.labels, w, x0, y0, cw, ch),
    }
}

/// Which sample each batch slot of a run draws: slot `k` (step x batch +
/// position) takes position `k` of a seeded permutation per epoch, or, with
/// hard-example sampling, with probability `share` a sample drawn in
/// proportion to its weight (its hardness under the starting network, see
/// `segnet::evaluate::sample_scores`). Both depend only on the seed and
/// `k`, so a resumed run draws what an uninterrupted one would.
#[derive(Clone, Debug)]
pub struct SampleOrder {
    seed: u64,
    n: usize,
    hard: Option<HardSampling>,
    /// The permutation of the current epoch, cached.
    epoch: Option<(u64, Vec<usize>)>,
}

/// Hard-example sampling: the share of slots drawn by weight, and the
/// weights' cumulative sums.
#[derive(Clone, Debug)]
struct HardSampling {
    share: f64,
    cumulative: Vec<f64>,
}

impl SampleOrder {
    /// Uniform epochs over `n` samples.
    pub fn new(seed: u64, n: usize) -> SampleOrder {
        assert!(n > 0, "no samples");
        SampleOrder {
            seed,
            n,
            hard: None,
            epoch: None,
        }
    }

    /// With a `share` of the slots drawn in proportion to `weights` (one per
    /// sample, finite, not negative, not all zero).
    pub fn with_hard_examples(mut self, share: f64, weights: &[f32]) -> SampleOrder {
        assert_eq!(weights.len(), self.n, "one weight per sample");
        let mut total = 0.0;
        let cumulative = weights
            .iter()
            .map(|&w| {
                assert!(w.is_finite() && w >= 0.0, "weights are finite and not negative");
                total += f64::from(w);
                total
            })
            .collect();
        assert!(total > 0.0, "some weight is positive");
        self.hard = Some(HardSampling { share, cumulative });
        self
    }

    /// The sample of slot `k`.
    pub fn sample(&mut self, k: u64) -> usize {
        if let Some(hard) = &self.hard {
            let mut rng = Rng::derived(self.seed, "hard", k);
            if rng.chance(hard.share) {
                let total = *hard.cumulative.last().expect("not empty");
                let u = rng.uniform(0.0, total);
                // The first sample whose cumulative weight exceeds u (never
                // a zero-weight one).
                let i = hard.cumulative.partition_point(|&c| c <= u);
                return i.min(self.n - 1);
            }
        }
        let n = self.n as u64;
        let (epoch, pos) = (k / n, (k % n) as usize);
        if self.epoch.as_ref().is_none_or(|(e, _)| *e != epoch) {
            let mut order: Vec<usize> = (0..self.n).collect();
            Rng::derived(self.seed, "epoch", epoch).shuffle(&mut order);
            self.epoch = Some((epoch, order));
        }
        self.epoch.as_ref().expect("cached").1[pos]
    }
}

/// Loads, augments and encodes batches on a background thread, in step order.
pub struct Loader {
    rx: Receiver<std::result::Result<Batch, String>>,
}

/// What the loader needs.
#[derive(Clone)]
pub struct LoaderSpec {
    /// The samples.
    pub index: SampleIndex,
    /// How they are normalised.
    pub input: InputSpec,
    /// Samples per batch.
    pub batch: usize,
    /// Random [width, height] windows of the samples (None: whole samples).
    pub crop: Option<[usize; 2]>,
    /// Views: zoom in (see [`zoom_in`]) half the time, by a factor drawn
    /// uniformly from [1, this].
    pub zoom_in: Option<f32>,
    /// Depth-noise augmentation's largest standard deviation (metres; see
    /// [`add_geometry_noise`]).
    pub depth_noise_m: Option<f32>,
    /// Hard-example sampling: the share of batch slots drawn in proportion
    /// to these per-sample weights (see [`SampleOrder`]).
    pub hard_examples: Option<(f64, std::sync::Arc<Vec<f32>>)>,
    /// The run's seed (batches, augmentation).
    pub seed: u64,
    /// The step the loader starts at (a resumed run's).
    pub first_step: u64,
    /// The step it stops before.
    pub steps: u64,
}

impl Loader {
    /// Starts the background loader thread.
    pub fn start(spec: LoaderSpec) -> Loader {
        let (tx, rx): (SyncSender<_>, _) = sync_channel(3);
        std::thread::spawn(move || {
            let mut order = SampleOrder::new(spec.seed, spec.index.items.len());
            if let Some((share, weights)) = &spec.hard_examples {
                order = order.with_hard_examples(*share, weights);
            }
            for step in spec.first_step..spec.steps {
                let mut samples = Vec::with_capacity(spec.batch);
                let mut failed = None;
                for j in 0..spec.batch {
                    let k = step * spec.batch as u64 + j as u64;
                    let idx = order.sample(k);
                    let mut rng = Rng::derived(spec.seed, "augment", k);
                    match spec.index.load(idx) {
                        Ok(mut s) => {
                            // Drawn only when configured, so runs without
                            // it keep their batches.
                            if let Some(max) = spec.zoom_in
                                && rng.chance(0.5)
                            {
                                s = zoom_in(&s, rng.uniform_f32(1.0, max), &mut rng);
                            }
                            if let Some(c) = spec.crop {
                                s = random_window(&s, c, &mut rng);
                            }
                            augment(&mut s, spec.index.task, &mut rng);
                            if let Some(max) = spec.depth_noise_m {
                                let sigma = rng.uniform_f32(0.0, max);
                                add_geometry_noise(&mut s, spec.index.task, sigma, &mut rng);
                            }
                            samples.push(s);
                        }
                        Err(e) => {
                            failed = Some(e.to_string());
                            break;
                        }
                    }
                }
                let msg = match failed {
                    Some(e) => Err(e),
                    None => {
                        let (h, w) = (samples[0].height, samples[0].width);
                        if samples.iter().any(|s| (s.height, s.width) != (h, w)) {
                            Err("samples of a batch differ in size; set a training crop".into())
                        } else {
                            let mut batch = Batch::new(samples.len(), h, w);
                            for (b, s) in samples.iter().enumerate() {
                                encode_into(s, &spec.input, &mut batch, b);
                            }
                            Ok(batch)
                        }
                    }
                };
                if tx.send(msg).is_err() {
                    return;
                }
            }
        });
        Loader { rx }
    }

    /// The next batch (in step order).
    pub fn next(&self) -> std::result::Result<Batch, String> {
        self.rx.recv().map_err(|_| "the data loader stopped".to_string())?
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flips_move_inputs_and_labels_together() {
        let s = Sample {
            width: 3,
            height: 2,
            rgb: (0..6).map(|i| [i as u8; 3]).collect(),
            geometry: (0..6).map(|i| i as f32).collect(),
            labels: (0..6).collect(),
        };
        for seed in 0..20 {
            let mut a = s.clone();
            augment(&mut a, Task::Map, &mut Rng::new(seed));
            for i in 0..6 {
                assert_eq!(a.labels[i] as f32, a.geometry[i]);
                assert_eq!(a.rgb[i][0], a.labels[i]);
            }
        }
    }

    #[test]
    fn sample_order_visits_every_sample_once_per_epoch() {
        let mut order = SampleOrder::new(1, 10);
        for epoch in 0..3 {
            let seen: std::collections::BTreeSet<usize> = (0..10).map(|k| order.sample(epoch * 10 + k)).collect();
            assert_eq!(seen.len(), 10, "epoch {epoch} visits every sample once");
        }
        // Slots are a function of the seed and the slot only (resuming).
        let first: Vec<usize> = (0..30).map(|k| order.sample(k)).collect();
        let mut fresh = SampleOrder::new(1, 10);
        assert_eq!(fresh.sample(17), first[17]);
        assert_ne!(first[..10], (0..10).collect::<Vec<_>>()[..], "shuffled");
    }

    #[test]
    fn hard_examples_are_drawn_in_proportion_to_their_weight() {
        let weights = [0.0, 1.0, 0.0, 3.0, 0.0, 0.0];
        let uniform = SampleOrder::new(4, 6);
        // Share 1: only the weighted samples, 1 : 3.
        let mut all_hard = uniform.clone().with_hard_examples(1.0, &weights);
        let slots = 40_000u64;
        let mut counts = [0usize; 6];
        for k in 0..slots {
            counts[all_hard.sample(k)] += 1;
        }
        assert_eq!(counts[0] + counts[2] + counts[4] + counts[5], 0, "{counts:?}");
        let ratio = counts[3] as f64 / counts[1] as f64;
        assert!((ratio - 3.0).abs() < 0.15, "{counts:?}");
        // Share 0.5: half the slots uniform (1/12 each), half by weight.
        let mut half = uniform.clone().with_hard_examples(0.5, &weights);
        let mut counts = [0usize; 6];
        for k in 0..slots {
            counts[half.sample(k)] += 1;
        }
        let want = [
            1.0 / 12.0,
            1.0 / 12.0 + 0.125,
            1.0 / 12.0,
            1.0 / 12.0 + 0.375,
            1.0 / 12.0,
            1.0 / 12.0,
        ];
        for (i, (&c, w)) in counts.iter().zip(want).enumerate() {
            let f = c as f64 / slots as f64;
            assert!((f - w).abs() < 0.01, "sample {i}: {f} vs {w}");
        }
        // The same seed and slot draw the same sample; another seed differs.
        let mut again = uniform.with_hard_examples(0.5, &weights);
        let a: Vec<usize> = (0..200).map(|k| again.sample(k)).collect();
        let b: Vec<usize> = (0..200).map(|k| half.sample(k)).collect();
        assert_eq!(a, b);
        let mut other = SampleOrder::new(5, 6).with_hard_examples(0.5, &weights);
        assert_ne!(a, (0..200).map(|k| other.sample(k)).collect::<Vec<_>>());
    }

    /// A 30x30 px object at 1 m on a table at 2 m, in a 320x240 view with
    /// an RGB ramp (red = x / 2, green = y).
    fn object_view() -> Sample {
        let (w, h) = (320, 240);
        let inside = |x: usize, y: usize| (145..175).contains(&x) && (105..135).contains(&y);
        let mut s = Sample {
            width: w,
            height: h,
            rgb: Vec::new(),
            geometry: Vec::new(),
            labels: Vec::new(),
        };
        for y in 0..h {
            for x in 0..w {
                s.rgb.push([(x / 2) as u8, y as u8, 7]);
                s.geometry.push(if inside(x, y) { 1.0 } else { 2.0 });
                s.labels.push(u8::from(inside(x, y)));
            }
        }
        // One invalid depth pixel inside the object.
        s.geometry[120 * w + 160] = f32::NAN;
        s
    }

    /// The noise has the asked standard deviation and zero mean on valid
    /// pixels, leaves invalid ones invalid, and keeps views' depth positive.
    #[test]
    fn geometry_noise_has_the_asked_sigma_and_spares_invalid_pixels() {
        let n = 40_000;
        let mut s = Sample {
            width: n,
            height: 1,
            rgb: vec![[0; 3]; n],
            geometry: vec![0.3; n],
            labels: vec![0; n],
        };
        s.geometry[7] = f32::NAN;
        let mut rng = Rng::new(5);
        add_geometry_noise(&mut s, Task::Map, 0.01, &mut rng);
        assert!(s.geometry[7].is_nan());
        let d: Vec<f64> = s
            .geometry
            .iter()
            .filter(|g| g.is_finite())
            .map(|&g| f64::from(g) - 0.3)
            .collect();
        let mean = d.iter().sum::<f64>() / d.len() as f64;
        let sd = (d.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / d.len() as f64).sqrt();
        // 40,000 draws: the mean within 4 standard errors, sigma within 2 %.
        assert!(mean.abs() < 4.0 * 0.01 / 200.0, "{mean}");
        assert!((sd - 0.01).abs() < 2e-4, "{sd}");
        let mut view = Sample {
            geometry: vec![0.001; n],
            ..s.clone()
        };
        add_geometry_noise(&mut view, Task::View, 0.01, &mut rng);
        assert!(view.geometry.iter().filter(|g| g.is_finite()).all(|&g| g >= 1e-4));
    }

    #[test]
    fn zoom_in_keeps_the_size_that_pixels_and_depth_imply() {
        let s = object_view();
        // Scale 1 from the corner is the identity.
        assert_eq!(
            format!("{:?}", zoom_window(&s, 1.0, [0.0, 0.0])),
            format!("{s:?}"),
            "NaN-aware equality"
        );
        // Scale 2 from (80, 60): every input pixel becomes 2x2 output pixels.
        let z = zoom_window(&s, 2.0, [80.0, 60.0]);
        let object = z.labels.iter().filter(|&&l| l == 1).count();
        assert_eq!(object, 4 * 900);
        for (i, (&l, &d)) in z.labels.iter().zip(&z.geometry).enumerate() {
            if d.is_nan() {
                assert_eq!(l, 1, "the invalid pixel stays inside the object");
            } else {
                assert_eq!(d, if l == 1 { 0.5 } else { 1.0 }, "pixel {i}");
            }
        }
        assert_eq!(z.geometry.iter().filter(|d| d.is_nan()).count(), 4);
        // A linear ramp resamples exactly (bilinear), up to rounding:
        // output x samples input x 80 + (x + 0.5) / 2, i.e. red (79.75 + x / 2) / 2.
        for x in [10usize, 100, 200, 300] {
            let want = (80.0 + (x as f32 + 0.5) / 2.0 - 0.5) / 2.0;
            let got = f32::from(z.rgb[100 * 320 + x][0]);
            assert!((got - want).abs() <= 1.0, "x {x}: {got} vs {want}");
            assert_eq!(z.rgb[100 * 320 + x][2], 7);
        }
        // Random places and factors: pixels x depth^2 (the object's implied
        // area) stays 900 px x 1 m^2, up to the outline's rounding.
        for seed in 0..12 {
            let mut rng = Rng::new(seed);
            let scale = 1.0 + 0.5 * (seed as f32 / 11.0);
            let z = zoom_in(&s, scale, &mut rng);
            let object = z.labels.iter().filter(|&&l| l == 1).count() as f32;
            let depth = 1.0 / scale;
            assert!(
                (object * depth * depth / 900.0 - 1.0).abs() < 0.1,
                "scale {scale}: {object} px at {depth} m"
            );
            assert!(z.geometry.iter().all(|&d| d.is_nan() || d == depth || d == 2.0 / scale));
        }
    }
}
