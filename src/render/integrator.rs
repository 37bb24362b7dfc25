//! The path integrator (`render.integrator = "path"`): unidirectional path
//! tracing with next-event estimation and multiple importance sampling
//! (power heuristic) over the directional lights, the area lights and the
//! environment; GGX gloss over the diffuse base ([`super::bsdf`]); Russian
//! roulette from the fourth bounce. Labels, instances and depth still come
//! from the pixel-centre ray of the direct render, so every ground-truth
//! output is the same under both integrators.
//!
//! Each pixel sample draws from a counter-based stream (seed, view, pixel,
//! sample x 1024 + dimension), so images are the same at any thread count
//! and sample s of a pixel does not depend on any other.
//!
//! Units: a directional light's `irradiance` of 1 makes a white Lambertian
//! surface facing it white under both integrators (its physical irradiance
//! is pi times that), and a uniform environment of radiance A gives the
//! direct integrator's ambient A.

use std::f32::consts::PI;

use glam::{Vec3, Vec3A};
use rayon::prelude::*;

use super::bsdf::Bsdf;
use super::camera::{OrthoCamera, PerspectiveCamera};
use super::cpu::{CpuTracer, has_avx2, jitter};
use super::film::Film;
use super::shade::{shadow_origin, texture_point};
use super::texture;
use super::{Frame, HeightMapImage};
use crate::geometry::{Intrinsics, Pose};
use crate::random::{sample_hash, unit_f32};

/// Salt of the path samples' stream (apart from the direct render's jitter).
pub(crate) const PATH_SALT: u32 = 0x2C1B_3C6D;
/// Stream dimensions reserved per pixel sample.
pub(crate) const DIMS_PER_SAMPLE: u32 = 1024;
/// Dimensions one bounce draws: light pick, light point (2), lobe and
/// direction (3), roulette.
const DIMS_PER_BOUNCE: u32 = 7;
// The deepest path (render.max_bounces <= 64) fits a sample's dimensions.
const _: () = assert!(2 + 64 * DIMS_PER_BOUNCE <= DIMS_PER_SAMPLE);
/// Bounces after which Russian roulette may end a path.
pub(crate) const ROULETTE_AFTER: u32 = 3;

/// The counter-based random numbers of one pixel sample.
#[derive(Clone, Copy, Debug)]
pub struct SampleStream {
    seed: u32,
    view: u32,
    pixel: u32,
    next: u32,
    /// Rays this sample's path has cast (closest-hit and shadow).
    rays: u32,
}

impl SampleStream {
    /// The stream of sample `sample` of a pixel.
    #[inline(always)]
    pub fn new(seed: u32, view: u32, pixel: u32, sample: u32) -> SampleStream {
        SampleStream {
            seed: seed ^ PATH_SALT,
            view,
            pixel,
            next: sample.wrapping_mul(DIMS_PER_SAMPLE),
            rays: 0,
        }
    }

    /// Rays the path traced with this stream has cast so far.
    pub fn rays(&self) -> u32 {
        self.rays
    }

    /// The next number in [0, 1).
    #[inline(always)]
    pub fn next_unit(&mut self) -> f32 {
        let u = unit_f32(sample_hash(self.seed, self.view, self.pixel, self.next));
        self.next = self.next.wrapping_add(1);
        u
    }
}

/// Power-heuristic weight of a strategy with pdf `a` against one with `b`.
#[inline(always)]
fn power_heuristic(a: f32, b: f32) -> f32 {
    let (a2, b2) = (a * a, b * b);
    if a2 + b2 > 0.0 { a2 / (a2 + b2) } else { 0.0 }
}

/// Which light sampling strategies the integrator combines (MIS is the
/// default; the others exist so tests can check they agree).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LightStrategy {
    /// Next-event estimation and BSDF sampling, power-heuristic weights.
    Mis,
    /// Next-event estimation only (emitters hit by BSDF rays are ignored).
    LightOnly,
    /// BSDF sampling only (no shadow rays toward area lights or the environment).
    BsdfOnly,
}

impl CpuTracer {
    /// Lights next-event estimation chooses among: directional, area, and
    /// the environment unless it is black.
    fn light_count(&self) -> usize {
        self.world.lights.len() + self.world.area_lights.len() + usize::from(!self.world.environment.is_black())
    }

    /// The nearest area light on a ray before `t_max`: (distance, index).
    #[inline(always)]
    fn area_light_hit(&self, o: Vec3A, d: Vec3A, t_max: f32) -> Option<(f32, usize)> {
        let mut best: Option<(f32, usize)> = None;
        for (i, light) in self.world.area_lights.iter().enumerate() {
            if let Some(t) = light.intersect(o, d, best.map_or(t_max, |b| b.0)) {
                best = Some((t, i));
            }
        }
        best
    }

    /// Whether anything (a triangle, the table, an area light other than
    /// `except`) blocks the segment from `o` along unit `d` before `t_max`.
    #[inline(always)]
    fn blocked(&self, o: Vec3A, d: Vec3A, t_max: f32, except: Option<usize>) -> bool {
        let by_light = (self.world.area_lights.iter().enumerate())
            .any(|(i, light)| Some(i) != except && light.intersect(o, d, t_max).is_some());
        by_light || self.segment_blocked(o, d, t_max)
    }

    /// Linear radiance arriving along the ray from `origin` in direction
    /// `dir` (any length), by path tracing with `stream`'s numbers.
    #[inline(always)]
    pub fn path_radiance(&self, origin: Vec3A, dir: Vec3A, stream: &mut SampleStream, strategy: LightStrategy) -> Vec3 {
        let w = &self.world;
        let max_bounces = w.render.max_bounces;
        let n_lights = self.light_count();
        if n_lights == 0 {
            return Vec3::ZERO;
        }
        let pick_pdf = 1.0 / n_lights as f32;
        let mut radiance = Vec3::ZERO;
        let mut beta = Vec3::ONE;
        let mut o = origin;
        let mut d = dir.normalize();
        // The BSDF pdf of the last bounce (0: a camera ray, no MIS).
        let mut bsdf_pdf = 0.0f32;
        let mut depth = 0u32;
        loop {
            let hit = self.closest(o, d, f32::INFINITY);
            stream.rays += 1;
            // Emitters met by this ray: an area light in front of the hit, or
            // the environment on a miss.
            let emitted = match self.area_light_hit(o, d, hit.t) {
                Some((t, i)) => {
                    let light = &w.area_lights[i];
                    Some((light.emitted(d), pick_pdf * light.pdf(d, t)))
                }
                None if !hit.is_hit() => {
                    let pdf = if w.environment.is_black() {
                        0.0
                    } else {
                        w.environment.pdf(d)
                    };
                    Some((w.environment.radiance(d), pick_pdf * pdf))
                }
                None => None,
            };
            if let Some((le, light_pdf)) = emitted {
                let weight = match (bsdf_pdf == 0.0, strategy) {
                    (true, _) => 1.0,
                    (false, LightStrategy::Mis) => power_heuristic(bsdf_pdf, light_pdf),
                    (false, LightStrategy::LightOnly) => 0.0,
                    (false, LightStrategy::BsdfOnly) => 1.0,
                };
                radiance += beta * le * weight;
                break;
            }
            let Some(sh) = self.surface(o, d, hit) else { break };
            if depth == max_bounces {
                break;
            }
            depth += 1;
            let s = &sh.surface;
            let material = &w.materials[s.material as usize];
            let albedo = texture::albedo(&material.albedo, texture_point(w, s));
            let bsdf = Bsdf::new(
                s.shading_normal,
                s.geometric_normal,
                -d,
                albedo.into(),
                &w.finishes[s.material as usize],
            );
            let p = shadow_origin(s);
            let n = bsdf.normal();

            // Next-event estimation: one light, chosen uniformly.
            let pick = ((stream.next_unit() * n_lights as f32) as usize).min(n_lights - 1);
            let (u1, u2) = (stream.next_unit(), stream.next_unit());
            if pick < w.lights.len() {
                let light = &w.lights[pick];
                let wi = Vec3A::from(light.direction);
                let (f, _) = bsdf.eval(wi);
                if f != Vec3A::ZERO && {
                    stream.rays += 1;
                    !self.blocked(p, wi, f32::INFINITY, None)
                } {
                    let e = light.irradiance * PI * wi.dot(n).max(0.0);
                    radiance += beta * Vec3::from(f) * e / pick_pdf;
                }
            } else if strategy != LightStrategy::BsdfOnly {
                let area = pick - w.lights.len();
                let sample = if area < w.area_lights.len() {
                    w.area_lights[area].sample(p, u1, u2).map(|ls| (ls, Some(area)))
                } else {
                    w.environment.sample(u1, u2).map(|ls| (ls, None))
                };
                if let Some((ls, except)) = sample
                    && ls.pdf > 0.0
                {
                    let (f, pdf_b) = bsdf.eval(ls.wi);
                    let t_max = if ls.distance.is_finite() {
                        ls.distance * (1.0 - 1e-4)
                    } else {
                        f32::INFINITY
                    };
                    if f != Vec3A::ZERO && {
                        stream.rays += 1;
                        !self.blocked(p, ls.wi, t_max, except)
                    } {
                        let light_pdf = ls.pdf * pick_pdf;
                        let weight = match strategy {
                            LightStrategy::Mis => power_heuristic(light_pdf, pdf_b),
                            _ => 1.0,
                        };
                        radiance += beta * Vec3::from(f) * ls.radiance * (ls.wi.dot(n).max(0.0) * weight / light_pdf);
                    }
                }
            }

            // Continue along a BSDF sample.
            let u = [stream.next_unit(), stream.next_unit(), stream.next_unit()];
            let Some(bs) = bsdf.sample(u) else { break };
            beta *= Vec3::from(bs.f) * (bs.wi.dot(n).max(0.0) / bs.pdf);
            bsdf_pdf = bs.pdf;
            o = p;
            d = bs.wi;
            let roulette = stream.next_unit();
            if depth > ROULETTE_AFTER {
                let survive = beta.max_element().min(0.95);
                if roulette >= survive {
                    break;
                }
                beta /= survive;
            }
            if !beta.is_finite() {
                break;
            }
        }
        radiance
    }

    /// A view's RGB by path tracing (`spp` samples per pixel, sample 0 at
    /// the pixel centre, the rest jittered as the direct render jitters
    /// them), developed by `film`; the other outputs come from `geometry`,
    /// the direct render of the same view.
    pub fn path_trace_view(&self, geometry: &mut Frame, spp: u32, seed: u32, view_index: u32) {
        let k = geometry.intrinsics;
        let cam = PerspectiveCamera::new(&k, &geometry.pose);
        let film = Film::new(&self.world.render.film);
        let w = k.width as usize;
        let avx2 = has_avx2();
        geometry.rgb.par_chunks_mut(w).enumerate().for_each(|(row, rgb)| {
            let mut means = [Vec3::ZERO; ROW_CHUNK];
            for start in (0..w).step_by(ROW_CHUNK) {
                let n = (w - start).min(ROW_CHUNK);
                let pixels = PixelRun { row, start, n };
                self.view_means(
                    avx2,
                    &cam,
                    pixels,
                    spp,
                    (seed, view_index),
                    LightStrategy::Mis,
                    &mut means,
                );
                for (i, out) in rgb[start..start + n].iter_mut().enumerate() {
                    let col = start + i;
                    let pixel = (row * w + col) as u32;
                    let axis = cam.direction(col as f32, row as f32);
                    let cos_axis = 1.0 / axis.length();
                    *out = film.develop(means[i], cos_axis, seed, view_index, pixel);
                }
            }
        });
    }

    /// The mean radiance of a run of pixels of a view row, on the widest
    /// instruction set the CPU has (the same bits either way: no FMA).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn view_means(
        &self,
        avx2: bool,
        cam: &PerspectiveCamera,
        pixels: PixelRun,
        spp: u32,
        key: (u32, u32),
        strategy: LightStrategy,
        out: &mut [Vec3; ROW_CHUNK],
    ) {
        #[cfg(target_arch = "x86_64")]
        if avx2 {
            // SAFETY: the CPU has AVX2 and SSE4.1 (`has_avx2`).
            unsafe { self.view_means_avx2(cam, pixels, spp, key, strategy, out) };
            return;
        }
        let _ = avx2;
        self.view_means_portable(cam, pixels, spp, key, strategy, out);
    }

    #[inline(always)]
    fn view_means_portable(
        &self,
        cam: &PerspectiveCamera,
        pixels: PixelRun,
        spp: u32,
        key: (u32, u32),
        strategy: LightStrategy,
        out: &mut [Vec3; ROW_CHUNK],
    ) {
        for (i, mean) in out.iter_mut().enumerate().take(pixels.n) {
            *mean = self.view_pixel_mean(cam, (pixels.start + i, pixels.row), spp, key, strategy);
        }
    }

    /// `view_means_portable` compiled with AVX2 and SSE4.1 (`floor` as one
    /// instruction, the texture hashes vectorised); FMA stays off.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,sse4.1")]
    unsafe fn view_means_avx2(
        &self,
        cam: &PerspectiveCamera,
        pixels: PixelRun,
        spp: u32,
        key: (u32, u32),
        strategy: LightStrategy,
        out: &mut [Vec3; ROW_CHUNK],
    ) {
        self.view_means_portable(cam, pixels, spp, key, strategy, out);
    }

    /// The mean radiance of `spp` path samples of a view's pixel (col, row):
    /// sample 0 through the centre, the rest jittered as the direct render
    /// jitters them; `key` is (seed, view index).
    #[inline(always)]
    fn view_pixel_mean(
        &self,
        cam: &PerspectiveCamera,
        (col, row): (usize, usize),
        spp: u32,
        (seed, view): (u32, u32),
        strategy: LightStrategy,
    ) -> Vec3 {
        let pixel = (row * cam.width as usize + col) as u32;
        let mut sum = Vec3::ZERO;
        for s in 0..spp {
            let (du, dv) = if s == 0 {
                (0.0, 0.0)
            } else {
                jitter(seed, view, pixel, s)
            };
            let dir = cam.direction(col as f32 + du, row as f32 + dv);
            let mut stream = SampleStream::new(seed, view, pixel, s);
            sum += self.path_radiance(cam.origin, dir, &mut stream, strategy);
        }
        sum / spp as f32
    }

    /// A height map's RGB by path tracing straight down (see
    /// `path_trace_view`); `geometry` is the direct render of the map.
    pub fn path_trace_heightmap(&self, geometry: &mut HeightMapImage, cam: &OrthoCamera, spp: u32, seed: u32) {
        let film = Film::new(&self.world.render.film);
        let cols = geometry.grid.cols as usize;
        geometry.rgb.par_chunks_mut(cols).enumerate().for_each(|(row, rgb)| {
            for (col, out) in rgb.iter_mut().enumerate() {
                let pixel = (row * cols + col) as u32;
                let mut sum = Vec3::ZERO;
                for s in 0..spp {
                    let (dr, dc) = if s == 0 {
                        (0.0, 0.0)
                    } else {
                        jitter(seed, u32::MAX, pixel, s)
                    };
                    let o = cam.origin(row as f64 + f64::from(dr), col as f64 + f64::from(dc));
                    let mut stream = SampleStream::new(seed, u32::MAX, pixel, s);
                    sum += self.path_radiance(o, OrthoCamera::DIRECTION, &mut stream, LightStrategy::Mis);
                }
                *out = film.develop(sum / spp as f32, 1.0, seed, u32::MAX, pixel);
            }
        });
    }

    /// A path-traced view's mean linear radiance per pixel (row-major),
    /// before the film: what the statistical tests compare.
    pub fn view_radiance(
        &self,
        k: &Intrinsics,
        pose: &Pose,
        spp: u32,
        seed: u32,
        strategy: LightStrategy,
    ) -> Vec<Vec3> {
        let cam = PerspectiveCamera::new(k, pose);
        let w = k.width as usize;
        let avx2 = has_avx2();
        let mut out = vec![Vec3::ZERO; k.pixel_count()];
        out.par_chunks_mut(w).enumerate().for_each(|(row, line)| {
            let mut means = [Vec3::ZERO; ROW_CHUNK];
            for start in (0..w).step_by(ROW_CHUNK) {
                let n = (w - start).min(ROW_CHUNK);
                self.view_means(
                    avx2,
                    &cam,
                    PixelRun { row, start, n },
                    spp,
                    (seed, 0),
                    strategy,
                    &mut means,
                );
                line[start..start + n].copy_from_slice(&means[..n]);
            }
        });
        out
    }
}

/// Pixels of a view row traced in one call: `n` from column `start`.
#[derive(Clone, Copy, Debug)]
struct PixelRun {
    row: usize,
    start: usize,
    n: usize,
}

/// Pixels per `PixelRun` (amortises the instruction-set dispatch).
const ROW_CHUNK: usize = 16;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_disjoint_per_sample() {
        let mut a = SampleStream::new(1, 2, 3, 0);
        let first: Vec<f32> = (0..DIMS_PER_BOUNCE * 4).map(|_| a.next_unit()).collect();
        let mut b = SampleStream::new(1, 2, 3, 1);
        let second: Vec<f32> = (0..DIMS_PER_BOUNCE * 4).map(|_| b.next_unit()).collect();
        assert_ne!(first, second);
        assert!(first.iter().all(|u| (0.0..1.0).contains(u)));
    }

    #[test]
    fn power_heuristic_weights_sum_to_one() {
        for (a, b) in [(1.0f32, 2.0f32), (0.1, 5.0), (3.0, 3.0)] {
            assert!((power_heuristic(a, b) + power_heuristic(b, a) - 1.0).abs() < 1e-6);
        }
        assert_eq!(power_heuristic(0.0, 0.0), 0.0);
    }
}
