//! Lights of the path integrator: rectangular area lights (sampled by
//! area, converted to solid angle) and the environment (a procedural
//! gradient, a uniform radiance, or an equirectangular image), importance
//! sampled through a piecewise-constant 2-D distribution over its
//! equirectangular texels. The directional lights stay in `World::lights`.

use std::f32::consts::PI;
use std::path::Path;

use glam::{Vec3, Vec3A};

use super::math;
use crate::colour::luminance;
use crate::scene::{AreaLight, Environment, SceneError};

/// A one-sided rectangular emitter.
#[derive(Clone, Copy, Debug)]
pub struct RectLight {
    /// Centre (world).
    pub center: Vec3A,
    /// Half edges (perpendicular).
    pub half_u: Vec3A,
    /// The other half edge.
    pub half_v: Vec3A,
    /// Unit normal of the emitting side (`half_u x half_v`).
    pub normal: Vec3A,
    /// Area (m^2).
    pub area: f32,
    /// Emitted radiance.
    pub radiance: Vec3,
}

/// A point sampled on a light, seen from a shading point.
#[derive(Clone, Copy, Debug)]
pub struct LightSample {
    /// Unit direction from the shading point to the light.
    pub wi: Vec3A,
    /// Distance to the sampled point (infinite for the environment).
    pub distance: f32,
    /// Solid-angle pdf of `wi`.
    pub pdf: f32,
    /// Radiance arriving along `wi` if unoccluded.
    pub radiance: Vec3,
}

impl RectLight {
    /// The render form of a scene's area light.
    pub fn new(a: &AreaLight) -> RectLight {
        let u = glam::DVec3::from(a.half_u);
        let v = glam::DVec3::from(a.half_v);
        let n = u.cross(v);
        RectLight {
            center: glam::DVec3::from(a.center).as_vec3().into(),
            half_u: u.as_vec3().into(),
            half_v: v.as_vec3().into(),
            normal: n.normalize().as_vec3().into(),
            area: (4.0 * n.length()) as f32,
            radiance: Vec3::from(a.radiance),
        }
    }

    /// Where the ray `o + t d` (0 < t < t_max) meets the rectangle, from
    /// either side.
    #[inline(always)]
    pub fn intersect(&self, o: Vec3A, d: Vec3A, t_max: f32) -> Option<f32> {
        let denom = d.dot(self.normal);
        if denom == 0.0 {
            return None;
        }
        let t = (self.center - o).dot(self.normal) / denom;
        if !(t > 0.0 && t < t_max) {
            return None;
        }
        let p = o + d * t - self.center;
        let su = p.dot(self.half_u) / self.half_u.length_squared();
        let sv = p.dot(self.half_v) / self.half_v.length_squared();
        (su.abs() <= 1.0 && sv.abs() <= 1.0).then_some(t)
    }

    /// Radiance leaving the light towards `-d` (d: the ray that met it).
    #[inline(always)]
    pub fn emitted(&self, d: Vec3A) -> Vec3 {
        if d.dot(self.normal) < 0.0 {
            self.radiance
        } else {
            Vec3::ZERO
        }
    }

    /// Solid-angle pdf of the area sampling, for a ray from a shading point
    /// along `d` (unit) that met the light at distance `t`.
    #[inline(always)]
    pub fn pdf(&self, d: Vec3A, t: f32) -> f32 {
        let cos = -d.dot(self.normal);
        if cos <= 0.0 { 0.0 } else { t * t / (cos * self.area) }
    }

    /// A uniformly sampled point of the light, seen from `p`.
    #[inline(always)]
    pub fn sample(&self, p: Vec3A, u1: f32, u2: f32) -> Option<LightSample> {
        let q = self.center + self.half_u * (2.0 * u1 - 1.0) + self.half_v * (2.0 * u2 - 1.0);
        let to = q - p;
        let d2 = to.length_squared();
        let distance = d2.sqrt();
        let wi = to / distance;
        let cos = -wi.dot(self.normal);
        if cos <= 0.0 || !distance.is_finite() || distance <= 0.0 {
            return None;
        }
        Some(LightSample {
            wi,
            distance,
            pdf: d2 / (cos * self.area),
            radiance: self.radiance,
        })
    }
}

/// A piecewise-constant distribution over `n` cells.
#[derive(Clone, Debug)]
struct Distribution1D {
    /// Cumulative, cdf[0] = 0, cdf[n] = 1.
    cdf: Vec<f32>,
    /// Integral of the function (cells of width 1/n).
    integral: f32,
}

impl Distribution1D {
    fn new(f: &[f32]) -> Distribution1D {
        let n = f.len();
        let mut cdf = Vec::with_capacity(n + 1);
        cdf.push(0.0f32);
        let mut acc = 0.0f64;
        for &v in f {
            acc += f64::from(v.max(0.0)) / n as f64;
            cdf.push(acc as f32);
        }
        let integral = acc as f32;
        if integral > 0.0 {
            for c in &mut cdf {
                *c /= integral;
            }
        } else {
            for (i, c) in cdf.iter_mut().enumerate() {
                *c = i as f32 / n as f32;
            }
        }
        *cdf.last_mut().expect("n + 1 entries") = 1.0;
        Distribution1D { cdf, integral }
    }

    fn len(&self) -> usize {
        self.cdf.len() - 1
    }

    /// (continuous sample in [0, 1), cell, density of the sample).
    fn sample(&self, u: f32) -> (f32, usize, f32) {
        let n = self.len();
        let cell = self.cdf.partition_point(|&c| c <= u).clamp(1, n) - 1;
        let width = self.cdf[cell + 1] - self.cdf[cell];
        let within = if width > 0.0 { (u - self.cdf[cell]) / width } else { 0.5 };
        let x = ((cell as f32 + within.clamp(0.0, 1.0)) / n as f32).min(1.0 - f32::EPSILON);
        (x, cell, width * n as f32)
    }

    fn density(&self, cell: usize) -> f32 {
        (self.cdf[cell + 1] - self.cdf[cell]) * self.len() as f32
    }
}

/// What the environment's radiance is.
#[derive(Clone, Debug)]
pub enum EnvironmentRadiance {
    /// The same radiance everywhere.
    Uniform(Vec3),
    /// Above the horizon `horizon` blends into `zenith` (by sqrt(z)); below it `ground`.
    Gradient {
        /// Straight up.
        zenith: Vec3,
        /// At the horizon.
        horizon: Vec3,
        /// Every direction below the horizon.
        ground: Vec3,
    },
    /// Equirectangular texels, row 0 at the zenith, column 0 looking along
    /// -x and the centre column along +x (after `rotation_rad` about +z).
    Image {
        /// Texels per row.
        width: usize,
        /// Rows.
        height: usize,
        /// Linear RGB radiance, row-major.
        texels: Vec<Vec3>,
        /// Rotation about +z (radians).
        rotation_rad: f32,
    },
}

/// The environment light.
#[derive(Clone, Debug)]
pub struct EnvironmentLight {
    radiance: EnvironmentRadiance,
    /// No light at all comes from it.
    black: bool,
    /// Over (row, column) of a `rows x cols` equirectangular grid.
    marginal: Distribution1D,
    conditional: Vec<Distribution1D>,
}

/// Resolution of the sampling grid of an analytic environment.
const ANALYTIC_GRID: (usize, usize) = (32, 64);

impl EnvironmentLight {
    /// A uniform environment.
    pub fn uniform(radiance: Vec3) -> EnvironmentLight {
        EnvironmentLight::tabulate(EnvironmentRadiance::Uniform(radiance))
    }

    /// Whether no light comes from it at all (then it is never sampled).
    pub fn is_black(&self) -> bool {
        self.black
    }

    /// Its radiance model (the GPU path uploads it).
    pub fn radiance_model(&self) -> &EnvironmentRadiance {
        &self.radiance
    }

    /// The sampling grid's rows and columns.
    pub fn sampling_grid(&self) -> (usize, usize) {
        (
            self.marginal.len(),
            self.conditional.first().map_or(0, Distribution1D::len),
        )
    }

    /// The cumulative distributions sampling uses: over rows (rows + 1
    /// entries), then each row's over columns (columns + 1 entries each).
    pub fn sampling_cdfs(&self) -> (&[f32], impl Iterator<Item = &[f32]>) {
        (&self.marginal.cdf, self.conditional.iter().map(|d| &d.cdf[..]))
    }

    fn radiance_is_black(radiance: &EnvironmentRadiance) -> bool {
        match radiance {
            EnvironmentRadiance::Uniform(l) => l.max_element() <= 0.0,
            EnvironmentRadiance::Gradient {
                zenith,
                horizon,
                ground,
            } => zenith.max(*horizon).max(*ground).max_element() <= 0.0,
            EnvironmentRadiance::Image { texels, .. } => texels.iter().all(|t| t.max_element() <= 0.0),
        }
    }

    /// The environment of a scene (images are read from their files).
    pub fn from_scene(env: &Environment) -> Result<EnvironmentLight, SceneError> {
        let radiance = match env {
            Environment::Gradient {
                zenith,
                horizon,
                ground,
            } => EnvironmentRadiance::Gradient {
                zenith: Vec3::from(*zenith),
                horizon: Vec3::from(*horizon),
                ground: Vec3::from(*ground),
            },
            Environment::Image {
                path,
                scale,
                rotation_rad,
            } => {
                let bad = |message: String| SceneError::Invalid {
                    file: path.clone(),
                    message,
                };
                let (w, h, texels) = crate::io::exr::read_rgb(Path::new(path)).map_err(|e| bad(e.to_string()))?;
                if w < 2 || h < 1 {
                    return Err(bad(format!("a {w}x{h} environment image is too small")));
                }
                if texels.iter().flatten().any(|v| !v.is_finite() || *v < 0.0) {
                    return Err(bad(
                        "the environment image holds negative, NaN or infinite values".into()
                    ));
                }
                EnvironmentRadiance::Image {
                    width: w as usize,
                    height: h as usize,
                    texels: texels.iter().map(|c| Vec3::from(*c) * *scale).collect(),
                    rotation_rad: *rotation_rad as f32,
                }
            }
        };
        Ok(EnvironmentLight::tabulate(radiance))
    }

    fn tabulate(radiance: EnvironmentRadiance) -> EnvironmentLight {
        let (rows, cols) = match &radiance {
            EnvironmentRadiance::Image { width, height, .. } => (*height, *width),
            _ => ANALYTIC_GRID,
        };
        let mut light = EnvironmentLight {
            black: EnvironmentLight::radiance_is_black(&radiance),
            radiance,
            marginal: Distribution1D::new(&[1.0]),
            conditional: Vec::new(),
        };
        let mut row_weights = Vec::with_capacity(rows);
        for r in 0..rows {
            let theta = (r as f32 + 0.5) / rows as f32 * PI;
            let row: Vec<f32> = (0..cols)
                .map(|c| {
                    let dir = direction_of((c as f32 + 0.5) / cols as f32, (r as f32 + 0.5) / rows as f32);
                    // A floor keeps every direction samplable (the pdf is then
                    // never zero where the radiance is not).
                    (luminance(light.texel_radiance(r, c, dir)) + 1e-4) * math::sin(theta)
                })
                .collect();
            let d = Distribution1D::new(&row);
            row_weights.push(d.integral);
            light.conditional.push(d);
        }
        light.marginal = Distribution1D::new(&row_weights);
        light
    }

    /// The radiance the sampling grid uses for a cell.
    fn texel_radiance(&self, row: usize, col: usize, dir: Vec3A) -> Vec3 {
        match &self.radiance {
            EnvironmentRadiance::Image { width, texels, .. } => texels[row * width + col],
            _ => self.radiance(dir),
        }
    }

    /// Radiance arriving from direction `d` (unit, world).
    #[inline(always)]
    pub fn radiance(&self, d: Vec3A) -> Vec3 {
        match &self.radiance {
            EnvironmentRadiance::Uniform(l) => *l,
            EnvironmentRadiance::Gradient {
                zenith,
                horizon,
                ground,
            } => {
                if d.z >= 0.0 {
                    horizon.lerp(*zenith, d.z.sqrt())
                } else {
                    *ground
                }
            }
            EnvironmentRadiance::Image {
                width,
                height,
                texels,
                rotation_rad,
            } => {
                let (u, v) = equirect_of(d, *rotation_rad);
                let c = ((u * *width as f32) as usize).min(width - 1);
                let r = ((v * *height as f32) as usize).min(height - 1);
                texels[r * width + c]
            }
        }
    }

    fn rotation(&self) -> f32 {
        match &self.radiance {
            EnvironmentRadiance::Image { rotation_rad, .. } => *rotation_rad,
            _ => 0.0,
        }
    }

    /// A direction sampled in proportion to the tabulated radiance x sin(theta).
    #[inline(always)]
    pub fn sample(&self, u1: f32, u2: f32) -> Option<LightSample> {
        let (v, row, pv) = self.marginal.sample(u1);
        let (u, _, pu) = self.conditional[row].sample(u2);
        let (sin, cos) = math::sin_cos(v * PI);
        if sin <= 0.0 {
            return None;
        }
        let phi = (u - 0.5) * 2.0 * PI + self.rotation();
        let (sp, cp) = math::sin_cos(phi);
        let wi = Vec3A::new(sin * cp, sin * sp, cos);
        let pdf = pu * pv / (2.0 * PI * PI * sin);
        Some(LightSample {
            wi,
            distance: f32::INFINITY,
            pdf,
            radiance: self.radiance(wi),
        })
    }

    /// The solid-angle pdf with which `sample` picks direction `d`.
    #[inline(always)]
    pub fn pdf(&self, d: Vec3A) -> f32 {
        let (u, v) = equirect_of(d, self.rotation());
        let rows = self.marginal.len();
        let row = ((v * rows as f32) as usize).min(rows - 1);
        let cond = &self.conditional[row];
        let col = ((u * cond.len() as f32) as usize).min(cond.len() - 1);
        let sin = math::sin(v * PI);
        if sin <= 0.0 {
            return 0.0;
        }
        self.marginal.density(row) * cond.density(col) / (2.0 * PI * PI * sin)
    }
}

/// Equirectangular coordinates (u along azimuth, v from the zenith) of a
/// direction, in [0, 1)^2: u = 0.5 looks along +x.
#[inline(always)]
fn equirect_of(d: Vec3A, rotation_rad: f32) -> (f32, f32) {
    let d = rotate_z(d, -rotation_rad);
    let phi = math::atan2(d.y, d.x); // -pi..pi, 0 along +x
    let u = (0.5 + phi / (2.0 * PI)).rem_euclid(1.0);
    let v = math::acos(d.z.clamp(-1.0, 1.0)) / PI;
    (u.min(1.0 - f32::EPSILON), v.min(1.0 - f32::EPSILON))
}

/// The direction of equirectangular coordinates (u, v), unrotated.
#[inline(always)]
fn direction_of(u: f32, v: f32) -> Vec3A {
    let phi = (u - 0.5) * 2.0 * PI;
    let theta = v * PI;
    let ((st, ct), (sp, cp)) = (math::sin_cos(theta), math::sin_cos(phi));
    Vec3A::new(st * cp, st * sp, ct)
}

#[inline(always)]
fn rotate_z(d: Vec3A, angle: f32) -> Vec3A {
    if angle == 0.0 {
        return d;
    }
    let (s, c) = math::sin_cos(angle);
    Vec3A::new(c * d.x - s * d.y, s * d.x + c * d.y, d.z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::random::{sample_hash, unit_f32};

    /// Midpoint quadrature of `f` over the sphere (800 x 1600 cells in
    /// theta, phi).
    fn sphere_quadrature(mut f: impl FnMut(Vec3A) -> f64) -> f64 {
        let (nt, np) = (800, 1600);
        let cell = (std::f64::consts::PI / nt as f64) * (std::f64::consts::TAU / np as f64);
        let mut total = 0.0f64;
        for i in 0..nt {
            let theta = (i as f64 + 0.5) / nt as f64 * std::f64::consts::PI;
            for j in 0..np {
                let phi = (j as f64 + 0.5) / np as f64 * std::f64::consts::TAU;
                let d = Vec3A::new(
                    (theta.sin() * phi.cos()) as f32,
                    (theta.sin() * phi.sin()) as f32,
                    theta.cos() as f32,
                );
                total += f(d) * theta.sin() * cell;
            }
        }
        total
    }

    fn image_light() -> EnvironmentLight {
        // A dim sky with one bright patch: a hard case for the sampler.
        let (w, h) = (32usize, 16usize);
        let texels = (0..w * h)
            .map(|i| {
                let (r, c) = (i / w, i % w);
                if (3..5).contains(&r) && (20..23).contains(&c) {
                    Vec3::new(50.0, 40.0, 30.0)
                } else {
                    Vec3::splat(0.2 + 0.01 * c as f32)
                }
            })
            .collect();
        EnvironmentLight::tabulate(EnvironmentRadiance::Image {
            width: w,
            height: h,
            texels,
            rotation_rad: 0.7,
        })
    }

    #[test]
    fn environment_pdf_integrates_to_one_and_matches_its_samples() {
        let gradient = EnvironmentLight::tabulate(EnvironmentRadiance::Gradient {
            zenith: Vec3::splat(2.0),
            horizon: Vec3::splat(0.5),
            ground: Vec3::splat(0.1),
        });
        for light in [image_light(), gradient, EnvironmentLight::uniform(Vec3::ONE)] {
            let total = sphere_quadrature(|d| f64::from(light.pdf(d)));
            assert!((total - 1.0).abs() < 2e-3, "pdf integrates to {total}");
            // Samples carry the pdf that `pdf` reports, and estimate the
            // irradiance-free integral of the radiance (its mean x 4 pi).
            let mut est = 0.0f64;
            let mut off_cell = 0;
            let n = 200_000;
            for k in 0..n {
                // (A direction exactly at a pole has no density: no sample.)
                let Some(s) = light.sample(unit_f32(sample_hash(1, k, 0, 0)), unit_f32(sample_hash(1, k, 1, 0))) else {
                    continue;
                };
                // `pdf` finds the sample's own cell (a sample within rounding
                // of a cell boundary may land in the neighbour).
                let p = light.pdf(s.wi);
                if (p - s.pdf).abs() > 1e-4 * s.pdf {
                    off_cell += 1;
                }
                assert_eq!(s.radiance, light.radiance(s.wi));
                est += f64::from(luminance(s.radiance) / s.pdf);
            }
            assert!(off_cell * 1000 < n, "{off_cell} samples outside their cell");
            est /= f64::from(n);
            let exact = sphere_quadrature(|d| f64::from(luminance(light.radiance(d))));
            assert!(
                (est - exact).abs() < 0.01 * exact,
                "sampled {est} vs quadrature {exact}"
            );
        }
    }

    #[test]
    fn rectangle_sampling_pdf_matches_intersection_pdf() {
        let light = RectLight::new(&AreaLight {
            center: [0.1, -0.2, 1.0],
            half_u: [0.2, 0.1, 0.0],
            half_v: [0.05, -0.1, 0.0],
            radiance: [3.0, 3.0, 3.0],
        });
        assert!(light.normal.z < 0.0);
        let p = Vec3A::new(0.3, 0.1, 0.0);
        for k in 0..1000 {
            let s = light
                .sample(p, unit_f32(sample_hash(2, k, 0, 0)), unit_f32(sample_hash(2, k, 1, 0)))
                .unwrap();
            let t = light
                .intersect(p, s.wi, f32::INFINITY)
                .expect("the sampled point is on the light");
            assert!((t - s.distance).abs() < 1e-5);
            assert!((light.pdf(s.wi, t) - s.pdf).abs() < 1e-3 * s.pdf);
            assert_eq!(light.emitted(s.wi), light.radiance);
        }
        // The back does not emit; rays beside it miss.
        assert_eq!(light.emitted(-Vec3A::Z), Vec3::ZERO);
        assert!(
            light
                .intersect(p, Vec3A::new(1.0, 0.0, 0.05).normalize(), f32::INFINITY)
                .is_none()
        );
    }
}
