//! Reflection for the path integrator: a GGX microfacet specular layer
//! (Trowbridge–Reitz distribution, height-correlated Smith masking-
//! shadowing, Schlick Fresnel) over a Lambertian base.
//!
//! f(wo, wi) = F(wo) D(h) G2(wo, wi) / (4 cos_o cos_i)
//!           + (1 - F(wo)) (1 - metalness) albedo / pi
//!
//! with F the Schlick reflectance at the viewing angle, F0 = 0.04-like for
//! dielectrics and the albedo for metals. Weighting the base by 1 - F(wo)
//! makes the layer conserve energy by construction: the specular lobe
//! alone reflects at most F(wo) (its D G2 part integrates to at most 1
//! against the cosine, the VNDF's normalisation), the base at most
//! 1 - F(wo). The tests check that by integration. Sampling picks the
//! specular lobe (visible-normal sampling, Heitz 2018) or the cosine-
//! weighted base; the pdf is the mixture of both.

use std::f32::consts::{FRAC_1_PI, PI};

use glam::Vec3A;

use super::math;
use crate::assets::Finish;
use crate::colour::luminance;

/// Smallest GGX alpha (a mirror-like finish stays a very narrow lobe).
const MIN_ALPHA: f32 = 1e-3;

/// An orthonormal frame around a unit normal (Duff et al. 2017).
#[derive(Clone, Copy, Debug)]
pub struct Frame {
    t: Vec3A,
    b: Vec3A,
    n: Vec3A,
}

impl Frame {
    /// The frame whose z axis is `n`.
    #[inline(always)]
    pub fn new(n: Vec3A) -> Frame {
        let sign = 1.0f32.copysign(n.z);
        let a = -1.0 / (sign + n.z);
        let b = n.x * n.y * a;
        Frame {
            t: Vec3A::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x),
            b: Vec3A::new(b, sign + n.y * n.y * a, -n.y),
            n,
        }
    }

    /// World to local.
    #[inline(always)]
    pub fn to_local(&self, v: Vec3A) -> Vec3A {
        Vec3A::new(v.dot(self.t), v.dot(self.b), v.dot(self.n))
    }

    /// Local to world.
    #[inline(always)]
    pub fn to_world(&self, v: Vec3A) -> Vec3A {
        self.t * v.x + self.b * v.y + self.n * v.z
    }
}

/// GGX normal distribution D(h) for a local half vector.
#[inline(always)]
pub fn ggx_d(h: Vec3A, alpha: f32) -> f32 {
    let a2 = alpha * alpha;
    let c2 = h.z * h.z;
    let d = c2 * (a2 - 1.0) + 1.0;
    a2 / (PI * d * d)
}

/// Smith's Lambda for GGX, of a local direction.
#[inline(always)]
pub fn ggx_lambda(w: Vec3A, alpha: f32) -> f32 {
    let c2 = w.z * w.z;
    let s2 = (1.0 - c2).max(0.0);
    if c2 <= 0.0 {
        return f32::INFINITY;
    }
    let t2 = s2 / c2;
    0.5 * (-1.0 + (1.0 + alpha * alpha * t2).sqrt())
}

/// Schlick's Fresnel reflectance for reflectance `f0` at normal incidence.
#[inline(always)]
pub fn schlick(f0: Vec3A, cos: f32) -> Vec3A {
    let m = (1.0 - cos).clamp(0.0, 1.0);
    let m2 = m * m;
    f0 + (Vec3A::ONE - f0) * (m2 * m2 * m)
}

/// A sampled direction.
#[derive(Clone, Copy, Debug)]
pub struct BsdfSample {
    /// The incident direction (world, unit).
    pub wi: Vec3A,
    /// f(wo, wi), without the cosine.
    pub f: Vec3A,
    /// Solid-angle pdf of `wi`.
    pub pdf: f32,
}

/// The BSDF at one shading point for one outgoing direction.
#[derive(Clone, Copy, Debug)]
pub struct Bsdf {
    frame: Frame,
    /// The geometric normal: directions below it never count.
    geometric: Vec3A,
    wo: Vec3A,
    alpha: f32,
    /// F(wo): the specular lobe's weight.
    specular: Vec3A,
    /// (1 - F(wo)) (1 - metalness) albedo / pi.
    diffuse: Vec3A,
    /// Probability of sampling the specular lobe.
    p_specular: f32,
}

impl Bsdf {
    /// The BSDF of a surface with shading normal `n` and geometric normal
    /// `g` (both facing the viewer), seen from `wo` (unit, towards the
    /// viewer), with base colour `albedo`.
    #[inline(always)]
    pub fn new(n: Vec3A, g: Vec3A, wo: Vec3A, albedo: Vec3A, finish: &Finish) -> Bsdf {
        // An interpolated normal can face away from the viewer; shade with
        // the geometric one there.
        let n = if n.dot(wo) > 1e-4 { n } else { g };
        let frame = Frame::new(n);
        let wo_local = frame.to_local(wo);
        let cos_o = wo_local.z.max(1e-4);
        let f0 = Vec3A::splat(finish.specular).lerp(albedo, finish.metalness);
        let specular = if finish.specular > 0.0 || finish.metalness > 0.0 {
            schlick(f0, cos_o)
        } else {
            Vec3A::ZERO
        };
        let diffuse = (Vec3A::ONE - specular) * (1.0 - finish.metalness) * albedo * FRAC_1_PI;
        let (ls, ld) = (luminance(specular.into()), luminance((diffuse * PI).into()));
        let p_specular = if ls <= 0.0 {
            0.0
        } else if ld <= 0.0 {
            1.0
        } else {
            (ls / (ls + ld)).clamp(0.1, 0.9)
        };
        Bsdf {
            frame,
            geometric: g,
            wo: Vec3A::new(wo_local.x, wo_local.y, cos_o),
            alpha: (finish.roughness * finish.roughness).max(MIN_ALPHA),
            specular,
            diffuse,
            p_specular,
        }
    }

    /// The shading normal the BSDF uses (cosines are taken with it).
    #[inline(always)]
    pub fn normal(&self) -> Vec3A {
        self.frame.n
    }

    /// Whether the surface has only the Lambertian base.
    pub fn is_lambertian(&self) -> bool {
        self.p_specular == 0.0
    }

    /// f(wo, wi) without the cosine, and the solid-angle pdf with which
    /// `sample` would choose `wi` (world, unit).
    #[inline(always)]
    pub fn eval(&self, wi: Vec3A) -> (Vec3A, f32) {
        if wi.dot(self.geometric) <= 0.0 {
            return (Vec3A::ZERO, 0.0);
        }
        let l = self.frame.to_local(wi);
        if l.z <= 0.0 {
            return (Vec3A::ZERO, 0.0);
        }
        let mut f = self.diffuse;
        let mut pdf = (1.0 - self.p_specular) * l.z * FRAC_1_PI;
        if self.p_specular > 0.0 {
            let (fs, ps) = self.specular_eval(l);
            f += fs;
            pdf += self.p_specular * ps;
        }
        (f, pdf)
    }

    /// The specular lobe's f and its own pdf at a local `l` above the surface.
    #[inline(always)]
    fn specular_eval(&self, l: Vec3A) -> (Vec3A, f32) {
        let o = self.wo;
        let h = (o + l).normalize_or_zero();
        if h.z <= 0.0 {
            return (Vec3A::ZERO, 0.0);
        }
        let d = ggx_d(h, self.alpha);
        let lo = ggx_lambda(o, self.alpha);
        let g2 = 1.0 / (1.0 + lo + ggx_lambda(l, self.alpha));
        let g1 = 1.0 / (1.0 + lo);
        let f = self.specular * (d * g2 / (4.0 * o.z * l.z));
        (f, g1 * d / (4.0 * o.z))
    }

    /// Samples an incident direction from three uniform numbers.
    #[inline(always)]
    pub fn sample(&self, u: [f32; 3]) -> Option<BsdfSample> {
        let l = if u[0] < self.p_specular {
            let h = sample_ggx_vndf(self.wo, self.alpha, u[1], u[2]);
            let l = 2.0 * self.wo.dot(h) * h - self.wo;
            if l.z <= 0.0 {
                return None;
            }
            l
        } else {
            cosine_hemisphere(u[1], u[2])
        };
        let wi = self.frame.to_world(l);
        let (f, pdf) = self.eval(wi);
        (pdf > 0.0).then_some(BsdfSample { wi, f, pdf })
    }

    /// The solid-angle pdf of the specular lobe over the whole sphere of
    /// local directions (for the tests: it must integrate to 1).
    pub fn specular_pdf_local(&self, l: Vec3A) -> f32 {
        let o = self.wo;
        let h = (o + l).normalize_or_zero();
        if h.z <= 0.0 || o.dot(h) <= 0.0 {
            return 0.0;
        }
        ggx_d(h, self.alpha) / (1.0 + ggx_lambda(o, self.alpha)) / (4.0 * o.z)
    }

    /// The local frame (for the tests).
    pub fn frame(&self) -> &Frame {
        &self.frame
    }
}

/// A cosine-weighted direction on the upper local hemisphere.
#[inline(always)]
pub fn cosine_hemisphere(u1: f32, u2: f32) -> Vec3A {
    let r = u1.sqrt();
    let phi = 2.0 * PI * u2;
    let (sin, cos) = math::sin_cos(phi);
    Vec3A::new(r * cos, r * sin, (1.0 - u1).max(0.0).sqrt())
}

/// A GGX visible normal for local view `wo` (Heitz 2018, "Sampling the
/// GGX Distribution of Visible Normals").
#[inline(always)]
pub fn sample_ggx_vndf(wo: Vec3A, alpha: f32, u1: f32, u2: f32) -> Vec3A {
    let vh = Vec3A::new(alpha * wo.x, alpha * wo.y, wo.z).normalize();
    let len2 = vh.x * vh.x + vh.y * vh.y;
    let t1 = if len2 > 0.0 {
        Vec3A::new(-vh.y, vh.x, 0.0) / len2.sqrt()
    } else {
        Vec3A::X
    };
    let t2 = vh.cross(t1);
    let r = u1.sqrt();
    let phi = 2.0 * PI * u2;
    let (sin_phi, cos_phi) = math::sin_cos(phi);
    let p1 = r * cos_phi;
    let s = 0.5 * (1.0 + vh.z);
    let p2 = (1.0 - s) * (1.0 - p1 * p1).max(0.0).sqrt() + s * r * sin_phi;
    let nh = t1 * p1 + t2 * p2 + vh * (1.0 - p1 * p1 - p2 * p2).max(0.0).sqrt();
    Vec3A::new(alpha * nh.x, alpha * nh.y, nh.z.max(0.0)).normalize()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::random::{sample_hash, unit_f32};

    fn finish(roughness: f32, metalness: f32, specular: f32) -> Finish {
        Finish {
            roughness,
            metalness,
            specular,
        }
    }

    /// A grey dielectric on a flat surface, seen at `theta` from the normal.
    fn grey_plastic(roughness: f32, theta: f32) -> Bsdf {
        Bsdf::new(
            Vec3A::Z,
            Vec3A::Z,
            view(theta),
            Vec3A::splat(0.5),
            &finish(roughness, 0.0, 0.04),
        )
    }

    fn view(theta: f32) -> Vec3A {
        Vec3A::new(theta.sin(), 0.0, theta.cos())
    }

    /// Midpoint quadrature over the sphere in polar coordinates around
    /// `axis`, cells packed towards it (z = 1 - 2 s^2 in the axis frame),
    /// fine enough for the narrow lobes that gather around the mirror
    /// direction.
    fn sphere_integral(axis: Vec3A, mut f: impl FnMut(Vec3A) -> f64, n_theta: usize, n_phi: usize) -> f64 {
        let frame = Frame::new(axis);
        let mut sum = 0.0;
        for i in 0..n_theta {
            let (s0, s1) = (i as f64 / n_theta as f64, (i + 1) as f64 / n_theta as f64);
            let (z0, z1) = (1.0 - 2.0 * s0 * s0, 1.0 - 2.0 * s1 * s1);
            let sm = 0.5 * (s0 + s1);
            let z = 1.0 - 2.0 * sm * sm;
            let r = (1.0 - z * z).max(0.0).sqrt();
            for j in 0..n_phi {
                let phi = (j as f64 + 0.5) / n_phi as f64 * std::f64::consts::TAU;
                let local = Vec3A::new((r * phi.cos()) as f32, (r * phi.sin()) as f32, z as f32);
                sum += f(frame.to_world(local)) * (z0 - z1) * std::f64::consts::TAU / n_phi as f64;
            }
        }
        sum
    }

    /// The mirror direction of a local view.
    fn mirror(wo: Vec3A) -> Vec3A {
        Vec3A::new(-wo.x, -wo.y, wo.z)
    }

    #[test]
    fn specular_sampling_pdf_integrates_to_one_over_the_sphere() {
        for roughness in [0.2f32, 0.4, 0.7, 1.0] {
            for theta in [0.0f32, 0.5, 1.0, 1.4] {
                let b = grey_plastic(roughness, theta);
                let total = sphere_integral(mirror(view(theta)), |l| f64::from(b.specular_pdf_local(l)), 1500, 600);
                assert!(
                    (total - 1.0).abs() < 5e-3,
                    "roughness {roughness} theta {theta}: {total}"
                );
            }
        }
    }

    #[test]
    fn mixture_pdf_integrates_to_one_over_the_hemisphere_less_the_lobe_below() {
        // eval's pdf is the mixture restricted to the upper hemisphere; with
        // the specular mass below the horizon added back it integrates to 1.
        for roughness in [0.3f32, 0.8] {
            for theta in [0.2f32, 1.2] {
                let b = grey_plastic(roughness, theta);
                let axis = mirror(view(theta));
                let above = sphere_integral(axis, |l| f64::from(b.eval(l).1), 1500, 600);
                let below = sphere_integral(
                    axis,
                    |l| {
                        if l.z < 0.0 {
                            f64::from(b.specular_pdf_local(l))
                        } else {
                            0.0
                        }
                    },
                    1500,
                    600,
                );
                let total = above + f64::from(b.p_specular) * below;
                assert!(
                    (total - 1.0).abs() < 5e-3,
                    "roughness {roughness} theta {theta}: {total}"
                );
            }
        }
    }

    #[test]
    fn directional_albedo_never_exceeds_one() {
        // A white base under a clear coat, a white metal, and a bare
        // specular lobe; every roughness and angle, by quadrature for rough
        // lobes and importance-sampled Monte Carlo (2^18 samples) for all.
        for &(metal, spec) in &[(0.0f32, 0.04f32), (1.0, 0.04), (0.0, 1.0)] {
            for roughness in [0.0f32, 0.05, 0.1, 0.25, 0.5, 0.75, 1.0] {
                for theta in [0.0f32, 0.3, 0.6, 0.9, 1.2, 1.45, 1.55] {
                    let b = Bsdf::new(
                        Vec3A::Z,
                        Vec3A::Z,
                        view(theta),
                        Vec3A::ONE,
                        &finish(roughness, metal, spec),
                    );
                    let n = 1 << 18;
                    let mut sum = 0.0f64;
                    let mut sum2 = 0.0f64;
                    for i in 0..n {
                        let u = [0, 1, 2].map(|d| unit_f32(sample_hash(7, i, d, 0)));
                        let v = match b.sample(u) {
                            Some(s) => f64::from(s.f.max_element() * s.wi.z / s.pdf),
                            None => 0.0,
                        };
                        sum += v;
                        sum2 += v * v;
                    }
                    let mean = sum / f64::from(n);
                    let err = ((sum2 / f64::from(n) - mean * mean).max(0.0) / f64::from(n)).sqrt();
                    assert!(
                        mean <= 1.0 + 4.0 * err + 1e-4,
                        "metal {metal} spec {spec} roughness {roughness} theta {theta}: {mean} +- {err}"
                    );
                    if roughness >= 0.25 {
                        let q = sphere_integral(
                            mirror(view(theta)),
                            |l| f64::from(b.eval(l).0.max_element() * l.z.max(0.0)),
                            1000,
                            400,
                        );
                        assert!(q <= 1.0 + 1e-3, "quadrature {q}, roughness {roughness} theta {theta}");
                        assert!(
                            (q - mean).abs() < 5.0 * err + 2e-3,
                            "metal {metal} spec {spec} roughness {roughness} theta {theta}: quadrature {q} vs sampled {mean} +- {err}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn a_lambertian_finish_is_albedo_over_pi_with_cosine_sampling() {
        let b = Bsdf::new(Vec3A::Z, Vec3A::Z, view(0.7), Vec3A::splat(0.6), &Finish::LAMBERTIAN);
        assert!(b.is_lambertian());
        let wi = Vec3A::new(0.3, -0.2, 0.9).normalize();
        let (f, pdf) = b.eval(wi);
        assert!((f - Vec3A::splat(0.6 / PI)).abs().max_element() < 1e-7);
        assert!((pdf - wi.z / PI).abs() < 1e-6);
        assert_eq!(b.eval(-wi).1, 0.0);
    }

    #[test]
    fn sampled_pdf_matches_eval_pdf() {
        let b = Bsdf::new(
            Vec3A::new(0.1, 0.2, 0.97).normalize(),
            Vec3A::Z,
            view(0.8),
            Vec3A::new(0.7, 0.4, 0.2),
            &finish(0.3, 0.0, 0.04),
        );
        for i in 0..1000 {
            let u = [0, 1, 2].map(|d| unit_f32(sample_hash(3, i, d, 0)));
            if let Some(s) = b.sample(u) {
                let (f, pdf) = b.eval(s.wi);
                assert_eq!(pdf, s.pdf);
                assert_eq!(f, s.f);
                assert!((s.wi.length() - 1.0).abs() < 1e-5);
            }
        }
    }
}
