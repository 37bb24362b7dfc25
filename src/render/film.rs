//! The film of path-traced images: exposure, optional sensor noise (shot
//! and read noise on the exposed linear signal) and natural vignetting,
//! then a tone curve and sRGB encoding. Noise draws come from a
//! counter-based stream per pixel, so images are the same at any thread
//! count.

use glam::Vec3;

use super::math;
use crate::colour::encode_rgb;
use crate::random::{sample_hash, unit_f32};
use crate::scene::{FilmConfig, ToneCurve};

/// Salt of the film's noise stream (apart from the pixel samples').
const FILM_SALT: u32 = 0x5F3A_9C21;

/// A configured film.
#[derive(Clone, Copy, Debug)]
pub struct Film {
    gain: f32,
    tone: ToneCurve,
    shot: f32,
    read: f32,
    vignetting: f32,
}

impl Film {
    /// The film of `config`.
    pub fn new(config: &FilmConfig) -> Film {
        Film {
            gain: math::pow(2.0, config.exposure_ev) as f32,
            tone: config.tone_curve,
            shot: config.shot_noise as f32,
            read: config.read_noise as f32,
            vignetting: config.vignetting as f32,
        }
    }

    /// The sRGB bytes of a pixel's mean linear radiance `c`. `cos_axis` is
    /// the cosine between the pixel's ray and the optical axis (1 for
    /// orthographic images); `(seed, view, pixel)` key its noise.
    #[inline(always)]
    pub fn develop(&self, c: Vec3, cos_axis: f32, seed: u32, view: u32, pixel: u32) -> [u8; 3] {
        let c2 = cos_axis * cos_axis;
        let fall_off = 1.0 - self.vignetting * (1.0 - c2 * c2);
        let mut x = c * (self.gain * fall_off);
        if self.shot > 0.0 || self.read > 0.0 {
            let s = seed ^ FILM_SALT;
            let channel = |v: f32, k: u32| {
                let sigma = (self.shot * v.max(0.0) + self.read * self.read).sqrt();
                (v + sigma * gaussian(s, view, pixel, k)).max(0.0)
            };
            x = Vec3::new(channel(x.x, 0), channel(x.y, 1), channel(x.z, 2));
        }
        encode_rgb(match self.tone {
            ToneCurve::Linear => x,
            ToneCurve::Filmic => Vec3::new(filmic(x.x), filmic(x.y), filmic(x.z)),
        })
    }
}

/// Narkowicz's fit of the ACES filmic curve (2015).
#[inline(always)]
pub fn filmic(x: f32) -> f32 {
    let x = x.max(0.0);
    ((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14)).clamp(0.0, 1.0)
}

/// A standard normal draw (Box–Muller) keyed by (seed, view, pixel, k).
#[inline(always)]
pub fn gaussian(seed: u32, view: u32, pixel: u32, k: u32) -> f32 {
    let u1 = 1.0 - unit_f32(sample_hash(seed, view, pixel, 2 * k));
    let u2 = unit_f32(sample_hash(seed, view, pixel, 2 * k + 1));
    (-2.0 * math::ln(u1)).sqrt() * math::cos(std::f32::consts::TAU * u2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_film_encodes_like_the_direct_integrator() {
        let film = Film::new(&FilmConfig::default());
        for i in 0..2000 {
            let c = Vec3::new(i as f32 * 7e-4, 0.3, 1.2 - i as f32 * 5e-4);
            assert_eq!(film.develop(c, 0.8, 1, 2, i), encode_rgb(c));
        }
    }

    #[test]
    fn filmic_curve_is_monotone_and_saturates() {
        let mut last = 0.0;
        for i in 0..10_000 {
            let y = filmic(i as f32 * 1e-3);
            assert!(y >= last);
            last = y;
        }
        assert!(filmic(0.0) == 0.0 && filmic(100.0) > 0.99);
    }

    #[test]
    fn noise_has_the_configured_variance() {
        let film = Film::new(&FilmConfig {
            shot_noise: 0.01,
            read_noise: 0.02,
            ..FilmConfig::default()
        });
        // Mean 0.25 exposed: sigma^2 = 0.01 * 0.25 + 0.02^2 = 0.0029.
        let n = 20_000u32;
        let values: Vec<f64> = (0..n)
            .map(|p| {
                let b = film.develop(Vec3::splat(0.25), 1.0, 9, 0, p);
                f64::from(crate::colour::srgb_to_linear(f32::from(b[1]) / 255.0))
            })
            .collect();
        let mean = values.iter().sum::<f64>() / f64::from(n);
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / f64::from(n);
        assert!((mean - 0.25).abs() < 0.003, "{mean}");
        // 8-bit quantisation adds about (step^2)/12, a few 1e-6 here.
        assert!((var - 0.0029).abs() < 0.0003, "{var}");
    }
}
