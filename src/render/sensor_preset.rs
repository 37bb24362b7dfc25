//! Named depth-sensor presets (`[render] depth_sensor = "d405"`, ...): the
//! published figures of four devices turned into the parameters of the
//! disparity model (structured light and active stereo) or the
//! time-of-flight model of [`super::sensor`]. Every figure's source is in
//! docs/rendering.md ("Device presets"); a value no device document gives
//! keeps the generic model's default and is marked so there.
//!
//! **Native pixels.** A device measures disparity in its own pixels, so a
//! preset computes disparity with the device's focal length (`d = f_native
//! B / z`), adds its noise and quantises it in native pixels, and converts
//! back to depth: the error in metres at a depth is the device's, whatever
//! the view camera's resolution. What is defined per pixel of the image
//! (the lateral jitter, the correlation window) is scaled by `fx_view /
//! f_native` into the view's pixels.

use rayon::prelude::*;

use super::film::gaussian;
use crate::fusion::FusionConfig;
use crate::geometry::Intrinsics;
use crate::scene::{DepthSensor, StructuredLightConfig, TofConfig};

/// A device's native depth image: its width and focal length (pixels).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NativeCamera {
    /// Native depth image width (pixels).
    pub width_px: u32,
    /// Native depth image height (pixels).
    pub height_px: u32,
    /// Native horizontal focal length (pixels).
    pub fx_px: f64,
}

impl NativeCamera {
    /// From a horizontal field of view (degrees).
    fn from_hfov(width_px: u32, height_px: u32, hfov_deg: f64) -> NativeCamera {
        NativeCamera {
            width_px,
            height_px,
            fx_px: 0.5 * f64::from(width_px) / (0.5 * hfov_deg).to_radians().tan(),
        }
    }

    /// View pixels per native pixel for the view camera `k`.
    pub fn view_px_per_native_px(&self, k: &Intrinsics) -> f64 {
        k.fx / self.fx_px
    }
}

/// How the disparity noise's standard deviation depends on depth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DisparityNoise {
    /// A constant standard deviation (in the disparity's pixels).
    Constant {
        /// Standard deviation (pixels).
        sigma_px: f64,
    },
    /// A published axial curve `sigma_z(z) = a + b (z - z0)^2` (metres),
    /// measured on the real device with its quantisation: the disparity
    /// noise is that curve in disparity, `sigma_z f B / z^2`, with the
    /// quantisation's own variance (`step^2 / 12`) taken out.
    Axial {
        /// Constant term (metres).
        a_m: f64,
        /// Quadratic term (metres per square metre).
        b_per_m: f64,
        /// Depth of the minimum (metres).
        z0_m: f64,
    },
}

impl DisparityNoise {
    /// The disparity noise (pixels of the disparity) at depth `z_m` for
    /// `focal_baseline = f B` (pixel metres) and quantisation `step_px`.
    pub fn sigma_px(&self, z_m: f32, focal_baseline: f32, step_px: f32) -> f32 {
        match *self {
            DisparityNoise::Constant { sigma_px } => sigma_px as f32,
            DisparityNoise::Axial { a_m, b_per_m, z0_m } => {
                let dz = z_m - z0_m as f32;
                let sigma_z = a_m as f32 + b_per_m as f32 * dz * dz;
                let sigma_d = sigma_z * focal_baseline / (z_m * z_m);
                (sigma_d * sigma_d - step_px * step_px / 12.0).max(0.0).sqrt()
            }
        }
    }
}

/// The disparity model as a view uses it: a generic
/// `[render.structured_light]` table, or a preset resolved for the view
/// camera.
#[derive(Clone, Debug, PartialEq)]
pub struct DisparityModel {
    /// Baseline, range, quantisation step (in the disparity's pixels),
    /// lateral jitter (view pixels), angle term, incidence limit, edges.
    /// `disparity_noise_px` is unused: `noise` replaces it.
    pub config: StructuredLightConfig,
    /// Focal length of the disparity (pixels): the device's for a
    /// preset, the view's for the generic model.
    pub focal_px: f64,
    /// The disparity noise.
    pub noise: DisparityNoise,
    /// Side of the square window over which the disparity noise is
    /// correlated (view pixels; below 2: independent per pixel).
    pub correlation_px: usize,
    /// What makes a pixel an edge pixel (which may drop out).
    pub edge: EdgeRule,
}

/// When a pixel is on a depth edge: its 3x3 neighbourhood has a pixel
/// without depth, or spans more than a threshold.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum EdgeRule {
    /// A depth span (metres): the generic model's `edge_threshold_m`.
    DepthSpan {
        /// Threshold (metres).
        metres: f32,
    },
    /// A disparity span (pixels of the disparity): the presets', so that
    /// a slanted plane far away (whose depth changes by millimetres per
    /// pixel) is not an edge while a step between objects is.
    DisparitySpan {
        /// Threshold (pixels).
        pixels: f32,
    },
}

/// The presets' edge threshold in disparity: the generic model's 10 mm at
/// 0.3 m on its camera (the default 320x240 view, fx = 277.1 px, 18 mm
/// baseline) is a disparity span of 277.1 * 0.018 * (1/0.29 - 1/0.30) =
/// 0.57 px; no device figure gives one.
pub const PRESET_EDGE_DISPARITY_PX: f32 = 0.57;

impl DisparityModel {
    /// The generic model of `[render.structured_light]` on the view `k`.
    pub fn generic(config: &StructuredLightConfig, k: &Intrinsics) -> DisparityModel {
        DisparityModel {
            config: config.clone(),
            focal_px: k.fx,
            noise: DisparityNoise::Constant {
                sigma_px: config.disparity_noise_px,
            },
            correlation_px: 0,
            edge: EdgeRule::DepthSpan {
                metres: config.edge_threshold_m as f32,
            },
        }
    }
}

/// RealSense D4xx: the RMS subpixel error of the depth (Intel's tuning
/// guide: RMS = z^2 * subpixel / (f B), subpixel about 0.08 px).
const D4_SUBPIXEL_RMS_PX: f64 = 0.08;
/// RealSense D4xx disparity resolution (Intel's subpixel-linearity white
/// paper: 1/32 px).
const D4_DISPARITY_STEP_PX: f64 = 1.0 / 32.0;

/// A device's disparity figures, in native pixels.
struct DisparityDevice {
    camera: NativeCamera,
    baseline_m: f64,
    range_m: [f64; 2],
    step_px: f64,
    noise: DisparityNoise,
    /// Lateral jitter (native pixels), or None for the generic default
    /// (in view pixels) where no figure is published.
    lateral_native_px: Option<f64>,
    /// Correlation window (native pixels; 0: none published).
    correlation_native_px: f64,
}

/// The published figures of a disparity preset (None for the others).
fn disparity_device(sensor: DepthSensor) -> Option<DisparityDevice> {
    // The D4 ASIC's quoted RMS includes its quantisation: take the
    // quantisation's variance out so the total is the quoted figure.
    let d4_noise = DisparityNoise::Constant {
        sigma_px: (D4_SUBPIXEL_RMS_PX.powi(2) - D4_DISPARITY_STEP_PX.powi(2) / 12.0).sqrt(),
    };
    // The D405 and D435 share the ASIC, the imagers and their optics.
    let d4 = |baseline_m: f64, range_m: [f64; 2]| DisparityDevice {
        camera: NativeCamera::from_hfov(848, 480, 87.0),
        baseline_m,
        range_m,
        step_px: D4_DISPARITY_STEP_PX,
        noise: d4_noise,
        lateral_native_px: None,
        correlation_native_px: 0.0,
    };
    match sensor {
        DepthSensor::D405 => Some(d4(0.018, [0.07, 1.0])),
        DepthSensor::D435 => Some(d4(0.050, [0.3, 3.0])),
        DepthSensor::KinectV1 => Some(DisparityDevice {
            camera: NativeCamera {
                width_px: 640,
                height_px: 480,
                fx_px: 580.0,
            },
            baseline_m: 0.075,
            range_m: [0.8, 4.0],
            step_px: 0.125,
            noise: DisparityNoise::Axial {
                a_m: 0.0012,
                b_per_m: 0.0019,
                z0_m: 0.4,
            },
            // Nguyen et al.: sigma_L = 0.8 px + 0.035 px theta / (pi/2 - theta).
            lateral_native_px: Some(0.8),
            correlation_native_px: 9.0,
        }),
        _ => None,
    }
}

/// The disparity model of a structured-light or active-stereo preset on
/// the view camera `k` (None for the other sensors).
pub fn disparity_preset(sensor: DepthSensor, k: &Intrinsics) -> Option<DisparityModel> {
    let d = disparity_device(sensor)?;
    let scale = d.camera.view_px_per_native_px(k);
    let generic = StructuredLightConfig::default();
    Some(DisparityModel {
        config: StructuredLightConfig {
            baseline_m: d.baseline_m,
            min_range_m: d.range_m[0],
            max_range_m: d.range_m[1],
            disparity_step_px: d.step_px,
            disparity_noise_px: 0.0,
            lateral_noise_px: d.lateral_native_px.map_or(generic.lateral_noise_px, |px| px * scale),
            ..generic
        },
        focal_px: d.camera.fx_px,
        noise: d.noise,
        correlation_px: (d.correlation_native_px * scale).round() as usize,
        edge: EdgeRule::DisparitySpan {
            pixels: PRESET_EDGE_DISPARITY_PX,
        },
    })
}

/// Azure Kinect DK, NFOV unbinned: the specification's random error bound
/// (metres), the reflectivity it holds down to, and the range (metres).
const AZURE_RANDOM_ERROR_M: f64 = 0.017;
const AZURE_MIN_REFLECTIVITY: f64 = 0.15;
const AZURE_RANGE_M: [f64; 2] = [0.5, 3.86];
/// Its systematic error bound: 11 mm + 0.1 % of the distance.
const AZURE_SYSTEMATIC_M: (f64, f64) = (0.011, 0.001);

/// The time-of-flight parameters of a preset (None for the others).
pub fn tof_preset(sensor: DepthSensor) -> Option<TofConfig> {
    match sensor {
        // Azure Kinect DK hardware specification, NFOV unbinned: 0.5-3.86 m,
        // random error sigma <= 17 mm (at 15 % reflectivity and beyond):
        // the noise term is set so that 15 % at 3.86 m, facing the camera,
        // has sigma = 17 mm; returns weaker than that worst case's
        // amplitude (0.15 / 3.86^2) are invalid.
        DepthSensor::AzureKinectNfov => {
            let far = AZURE_RANGE_M[1];
            Some(TofConfig {
                min_range_m: AZURE_RANGE_M[0],
                max_range_m: far,
                noise_base_m: 0.0,
                noise_per_m2: AZURE_RANDOM_ERROR_M * AZURE_MIN_REFLECTIVITY / (far * far),
                min_amplitude: AZURE_MIN_REFLECTIVITY / (far * far) * 0.99,
                ..TofConfig::default()
            })
        }
        _ => None,
    }
}

/// The native camera of a preset (None for ideal and generic models).
pub fn native_camera(sensor: DepthSensor) -> Option<NativeCamera> {
    match sensor {
        DepthSensor::AzureKinectNfov => Some(NativeCamera::from_hfov(640, 576, 75.0)),
        other => disparity_device(other).map(|d| d.camera),
    }
}

/// The measurable range of a preset (metres).
pub fn preset_range_m(sensor: DepthSensor) -> Option<[f64; 2]> {
    match sensor {
        DepthSensor::AzureKinectNfov => tof_preset(sensor).map(|t| [t.min_range_m, t.max_range_m]),
        other => disparity_device(other).map(|d| d.range_m),
    }
}

/// The published axial figure of a preset at depth `z_m` (metres), from
/// the same figures the preset is built from: Nguyen et al.'s curve
/// (Kinect v1, 10-60 degrees), Intel's RMS = z^2 * subpixel / (f B)
/// (D4xx), the specification's bound (Azure Kinect); None for the others.
pub fn published_sigma_m(sensor: DepthSensor, z_m: f64) -> Option<f64> {
    if sensor == DepthSensor::AzureKinectNfov {
        return Some(AZURE_RANDOM_ERROR_M);
    }
    let d = disparity_device(sensor)?;
    Some(match d.noise {
        DisparityNoise::Axial { a_m, b_per_m, z0_m } => a_m + b_per_m * (z_m - z0_m).powi(2),
        DisparityNoise::Constant { .. } => z_m * z_m * D4_SUBPIXEL_RMS_PX / (d.camera.fx_px * d.baseline_m),
    })
}

/// The published axial figure of a preset as sigma(z) = base + per_m z +
/// per_m2 z^2 (metres; [`published_sigma_m`] expanded): Nguyen's
/// a + b (z - z0)^2, Intel's z^2 subpixel / (f B), the Azure Kinect's
/// constant bound; None for the others. None of them has an incidence
/// term inside its published validity (Nguyen's curve holds for 10-60
/// degrees, Intel's RMS is quoted for a facing wall, the Azure Kinect's is
/// a bound), so the fusion's weight depends on depth only.
pub fn published_sigma_terms(sensor: DepthSensor) -> Option<[f64; 3]> {
    if sensor == DepthSensor::AzureKinectNfov {
        return Some([AZURE_RANDOM_ERROR_M, 0.0, 0.0]);
    }
    let d = disparity_device(sensor)?;
    Some(match d.noise {
        DisparityNoise::Axial { a_m, b_per_m, z0_m } => [a_m + b_per_m * z0_m * z0_m, -2.0 * b_per_m * z0_m, b_per_m],
        DisparityNoise::Constant { .. } => [0.0, 0.0, D4_SUBPIXEL_RMS_PX / (d.camera.fx_px * d.baseline_m)],
    })
}

/// The fusion parameters for depth from `sensor`: with
/// `[fusion] sensor_aware`, sigma(z) becomes the preset's published curve
/// ([`published_sigma_terms`]); otherwise, or for a sensor without
/// published figures, `config` unchanged.
pub fn sensor_aware_fusion(config: &FusionConfig, sensor: DepthSensor) -> FusionConfig {
    match published_sigma_terms(sensor) {
        Some([base, per_m, per_m2]) if config.sensor_aware => FusionConfig {
            sigma_base_m: base,
            sigma_per_m: per_m,
            sigma_per_m2: per_m2,
            ..config.clone()
        },
        _ => config.clone(),
    }
}

/// The published bias bound at depth `z_m` (metres), where a device
/// document gives one: the Azure Kinect's systematic error.
pub fn published_bias_bound_m(sensor: DepthSensor, z_m: f64) -> Option<f64> {
    let (base, share) = AZURE_SYSTEMATIC_M;
    (sensor == DepthSensor::AzureKinectNfov).then_some(base + share * z_m)
}

/// Unit normal draws per pixel of a `w` x `h` view, correlated over a
/// square window of `window` pixels: the sum of independent normals over
/// the window (clamped at the image border) divided by the square root of
/// their count, as a block matcher averages its window's errors. Draw 5
/// of each pixel's stream; a function of the seed, view and window only.
pub fn correlated_normals(w: usize, h: usize, window: usize, seed: u32, view: u32) -> Vec<f32> {
    let white: Vec<f32> = (0..w * h)
        .into_par_iter()
        .map(|i| gaussian(seed, view, i as u32, 5))
        .collect();
    let (before, after) = (window / 2, window - 1 - window / 2);
    let span = |i: usize, n: usize| i.saturating_sub(before)..(i + after + 1).min(n);
    // Horizontal window sums, then vertical sums of those, each in order.
    let mut across = vec![0.0f32; w * h];
    across.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let src = &white[y * w..(y + 1) * w];
        for (x, out) in row.iter_mut().enumerate() {
            *out = src[span(x, w)].iter().sum();
        }
    });
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let rows = span(y, h);
        let count_y = rows.len() as f32;
        for (x, out) in row.iter_mut().enumerate() {
            let sum: f32 = rows.clone().map(|yy| across[yy * w + x]).sum();
            *out = sum / (count_y * span(x, w).len() as f32).sqrt();
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn native_focal_lengths_follow_the_fields_of_view() {
        // 848 px over 87 degrees: f = 424 / tan(43.5 deg).
        let d435 = native_camera(DepthSensor::D435).unwrap();
        assert!((d435.fx_px - 424.0 / 43.5f64.to_radians().tan()).abs() < 1e-9);
        assert!((d435.fx_px - 446.8).abs() < 0.1, "{}", d435.fx_px);
        assert_eq!(native_camera(DepthSensor::KinectV1).unwrap().fx_px, 580.0);
        assert!(native_camera(DepthSensor::Ideal).is_none());
        assert!(native_camera(DepthSensor::StructuredLight).is_none());
    }

    #[test]
    fn the_axial_curve_in_disparity_gives_back_nguyens_sigma_with_the_quantisation() {
        let noise = DisparityNoise::Axial {
            a_m: 0.0012,
            b_per_m: 0.0019,
            z0_m: 0.4,
        };
        let (fb, step) = (580.0f32 * 0.075, 0.125f32);
        for z in [1.0f32, 1.5, 2.5] {
            let sigma_d = noise.sigma_px(z, fb, step);
            let total_d = (sigma_d * sigma_d + step * step / 12.0).sqrt();
            let sigma_z = total_d * z * z / fb;
            let nguyen = 0.0012 + 0.0019 * (z - 0.4) * (z - 0.4);
            assert!((sigma_z - nguyen).abs() < 1e-6, "{z} m: {sigma_z} vs {nguyen}");
        }
    }

    #[test]
    fn correlated_normals_have_unit_variance_and_the_window_as_their_correlation() {
        let (w, h, window) = (200, 150, 6);
        let n = correlated_normals(w, h, window, 3, 1);
        let inner: Vec<f64> = (window..h - window)
            .flat_map(|y| (window..w - window).map(move |x| (x, y)))
            .map(|(x, y)| f64::from(n[y * w + x]))
            .collect();
        let mean = inner.iter().sum::<f64>() / inner.len() as f64;
        let var = inner.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / inner.len() as f64;
        assert!(
            mean.abs() < 0.05 && (var - 1.0).abs() < 0.08,
            "mean {mean}, variance {var}"
        );
        // A box of side k has the triangle 1 - |d| / k as its autocorrelation.
        let corr = |d: usize| {
            let (mut s, mut c) = (0.0, 0);
            for y in 0..h {
                for x in 0..w - d {
                    s += f64::from(n[y * w + x]) * f64::from(n[y * w + x + d]);
                    c += 1;
                }
            }
            s / c as f64
        };
        for d in [1usize, 3, 6, 8] {
            let expected = (1.0 - d as f64 / window as f64).max(0.0);
            assert!((corr(d) - expected).abs() < 0.06, "lag {d}: {} vs {expected}", corr(d));
        }
        assert_eq!(n, correlated_normals(w, h, window, 3, 1));
        assert_ne!(n, correlated_normals(w, h, window, 3, 2));
    }
    /// The fusion's sigma(z) from a preset's terms is the published curve
    /// (Nguyen's, Intel's, the Azure Kinect's bound) over each preset's
    /// range; without `sensor_aware`, or for a generic model, the fusion's
    /// own terms stay.
    #[test]
    fn sensor_aware_fusion_takes_the_published_curve() {
        let aware = FusionConfig {
            sensor_aware: true,
            ..FusionConfig::default()
        };
        for sensor in DepthSensor::PRESETS {
            let f = sensor_aware_fusion(&aware, sensor);
            let [lo, hi] = preset_range_m(sensor).unwrap();
            for i in 0..=50 {
                let z = lo + (hi - lo) * f64::from(i) / 50.0;
                let published = published_sigma_m(sensor, z).unwrap();
                assert!((f.sigma(z) / published - 1.0).abs() < 1e-12, "{sensor:?} at {z} m");
            }
            let plain = sensor_aware_fusion(&FusionConfig::default(), sensor);
            assert_eq!(plain, FusionConfig::default());
        }
        // Hand-computed: Intel's RMS for the D405 at 0.5 m with f = 446.8 px
        // and B = 18 mm is 0.25 * 0.08 / 8.04 = 2.5 mm; Nguyen's at 2 m, 6.06 mm.
        let d405 = sensor_aware_fusion(&aware, DepthSensor::D405);
        assert!((d405.sigma(0.5) - 0.0025).abs() < 2e-5, "{}", d405.sigma(0.5));
        let kinect = sensor_aware_fusion(&aware, DepthSensor::KinectV1);
        assert!((kinect.sigma(2.0) - 0.006064).abs() < 1e-9, "{}", kinect.sigma(2.0));
        for generic in [
            DepthSensor::Ideal,
            DepthSensor::StructuredLight,
            DepthSensor::Tof,
            DepthSensor::Stereo,
        ] {
            assert_eq!(sensor_aware_fusion(&aware, generic), aware);
        }
    }
}
