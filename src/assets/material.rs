//! Materials: a Lambertian albedo given by a procedural texture, and the
//! [`Finish`] the path integrator layers over it (GGX gloss, metalness).
//!
//! Colours are **linear** RGB in [0, 1] (converted to sRGB only when an image
//! is written). Textures are evaluated at a 3-D point: object-local
//! coordinates for objects (so a texture moves with its object), world
//! coordinates for the table. Evaluation lives in `render::texture`; this
//! module only describes materials and samples them.

use crate::colour::srgb_to_linear;
use serde::{Deserialize, Serialize};

use crate::random::Rng;

/// A linear RGB colour.
pub type Rgb = [f32; 3];

/// A procedural albedo texture.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Texture {
    /// One colour.
    Plain {
        /// Linear RGB.
        color: Rgb,
    },
    /// Fractal value noise blending two colours (plastics, stone, fabric).
    Noise {
        /// The first colour (linear RGB).
        color_a: Rgb,
        /// The second colour.
        color_b: Rgb,
        /// Feature size of the noise (metres).
        scale_m: f32,
        /// Octaves of fractal noise (1–8).
        octaves: u32,
    },
    /// A checkerboard in the x-y plane.
    Checker {
        /// The colour of even squares (linear RGB).
        color_a: Rgb,
        /// The colour of odd squares.
        color_b: Rgb,
        /// Side of a square (metres).
        square_m: f32,
    },
    /// Wood grain: noisy rings around an axis parallel to y, seen from above.
    Wood {
        /// The light wood colour (linear RGB).
        color_light: Rgb,
        /// The dark ring colour.
        color_dark: Rgb,
        /// Distance between rings (metres).
        ring_spacing_m: f32,
        /// How strongly noise warps the rings.
        distortion: f32,
        /// Seed of the warp noise.
        seed: u32,
    },
    /// Small flecks of a second colour on a base colour (speckled plastic).
    Speckle {
        /// The base colour (linear RGB).
        base: Rgb,
        /// The fleck colour.
        fleck: Rgb,
        /// Side of a fleck cell (metres).
        cell_m: f32,
        /// Share of cells that hold a fleck (0–1).
        density: f32,
    },
    /// Stripes along an axis (aircraft liveries): `color_b` where
    /// |p . axis - offset_m| < half_width_m, else `color_a`.
    Band {
        /// The colour off the band (linear RGB).
        color_a: Rgb,
        /// The colour of the band.
        color_b: Rgb,
        /// The axis along which the band is measured (object frame, unit).
        axis: [f32; 3],
        /// Where the band's centre lies along the axis (metres).
        offset_m: f32,
        /// Half the band's width (metres).
        half_width_m: f32,
    },
}

/// A Lambertian material.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Material {
    /// A name for listings and OBJ materials.
    pub name: String,
    /// The albedo texture.
    pub albedo: Texture,
}

impl Material {
    /// A one-colour material.
    pub fn plain(name: &str, color: Rgb) -> Material {
        Material {
            name: name.to_string(),
            albedo: Texture::Plain { color },
        }
    }

    /// The mean colour (used for mesh export and quick previews).
    pub fn mean_color(&self) -> Rgb {
        match &self.albedo {
            Texture::Plain { color } => *color,
            Texture::Noise { color_a, color_b, .. } | Texture::Checker { color_a, color_b, .. } => {
                mix(*color_a, *color_b, 0.5)
            }
            Texture::Wood {
                color_light,
                color_dark,
                ..
            } => mix(*color_light, *color_dark, 0.4),
            Texture::Speckle {
                base, fleck, density, ..
            } => mix(*base, *fleck, *density),
            Texture::Band { color_a, .. } => *color_a,
        }
    }

    /// Checks colours and scales, naming the problem.
    pub fn check(&self) -> Result<(), String> {
        let colors: Vec<&Rgb> = match &self.albedo {
            Texture::Plain { color } => vec![color],
            Texture::Noise {
                color_a,
                color_b,
                scale_m,
                ..
            } => {
                positive(*scale_m, "scale_m")?;
                vec![color_a, color_b]
            }
            Texture::Checker {
                color_a,
                color_b,
                square_m,
            } => {
                positive(*square_m, "square_m")?;
                vec![color_a, color_b]
            }
            Texture::Wood {
                color_light,
                color_dark,
                ring_spacing_m,
                ..
            } => {
                positive(*ring_spacing_m, "ring_spacing_m")?;
                vec![color_light, color_dark]
            }
            Texture::Speckle {
                base, fleck, cell_m, ..
            } => {
                positive(*cell_m, "cell_m")?;
                vec![base, fleck]
            }
            Texture::Band { color_a, color_b, .. } => vec![color_a, color_b],
        };
        for c in colors {
            if c.iter().any(|v| !v.is_finite() || *v < 0.0 || *v > 1.0) {
                return Err(format!("material '{}': colour {c:?} is outside [0, 1]", self.name));
            }
        }
        Ok(())
    }
}

/// How glossy a material is, for the path integrator (`render.integrator =
/// "path"`): a GGX microfacet specular layer over the Lambertian albedo.
/// The direct integrator ignores it. [`Finish::LAMBERTIAN`] has no layer.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Finish {
    /// Perceptual roughness in [0, 1] (GGX alpha = roughness^2).
    pub roughness: f32,
    /// 0 = dielectric (diffuse base under a clear coat), 1 = metal (the
    /// albedo tints the reflection and there is no diffuse base).
    pub metalness: f32,
    /// A dielectric's reflectance at normal incidence (0.04 for plastics
    /// and varnish; 0 = no specular layer).
    pub specular: f32,
}

impl Finish {
    /// A purely Lambertian surface (what the direct integrator shades).
    pub const LAMBERTIAN: Finish = Finish {
        roughness: 1.0,
        metalness: 0.0,
        specular: 0.0,
    };

    /// Checks the ranges, naming the problem.
    pub fn check(&self) -> Result<(), String> {
        for (name, v) in [
            ("roughness", self.roughness),
            ("metalness", self.metalness),
            ("specular", self.specular),
        ] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(format!("finish.{name} must be in [0, 1] (got {v})"));
            }
        }
        Ok(())
    }

    /// A finish sampled for a material from its role (the procedural
    /// assets' material names, or "table" with its texture family):
    /// glossy key caps, matte remote bodies, painted or metallic plane
    /// skins, varnished wood, cloth-like plain table covers.
    pub fn sample_for(name: &str, albedo: &Texture, rng: &mut Rng) -> Finish {
        let dielectric = |rng: &mut Rng, lo: f32, hi: f32| Finish {
            roughness: rng.uniform_f32(lo, hi),
            metalness: 0.0,
            specular: 0.04,
        };
        match name {
            "keyboard_keys" | "remote_buttons" | "remote_power" | "remote_dpad" => dielectric(rng, 0.15, 0.35),
            "keyboard_body" | "keyboard_accent" => dielectric(rng, 0.35, 0.6),
            "remote_body" => dielectric(rng, 0.45, 0.75),
            "plane_fuselage" | "plane_wings" | "plane_tail" | "plane_engines" => {
                if rng.chance(0.3) {
                    Finish {
                        roughness: rng.uniform_f32(0.2, 0.45),
                        metalness: 1.0,
                        specular: 0.04,
                    }
                } else {
                    dielectric(rng, 0.2, 0.45)
                }
            }
            "table" => match albedo {
                Texture::Wood { .. } => dielectric(rng, 0.2, 0.4),
                Texture::Plain { .. } => dielectric(rng, 0.8, 1.0),
                Texture::Checker { .. } => dielectric(rng, 0.6, 0.9),
                _ => dielectric(rng, 0.4, 0.8),
            },
            // Loaded meshes and anything else: a moderately rough plastic.
            _ => dielectric(rng, 0.4, 0.7),
        }
    }
}

fn positive(v: f32, name: &str) -> Result<(), String> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(format!("{name} must be > 0 (got {v})"))
    }
}

/// Linear interpolation between two colours (`t` = 0 gives `a`).
pub fn mix(a: Rgb, b: Rgb, t: f32) -> Rgb {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// A colour given as sRGB bytes, in linear RGB.
pub fn rgb8(r: u8, g: u8, b: u8) -> Rgb {
    [r, g, b].map(|v| srgb_to_linear(f32::from(v) / 255.0))
}

/// Named colour families; objects and tables draw from overlapping ones so
/// that colour alone never identifies a class.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Palette {
    /// Near black.
    Black,
    /// Dark grey.
    DarkGrey,
    /// Mid grey.
    Grey,
    /// Silver and light grey.
    Silver,
    /// White and off-white.
    White,
    /// Beige and cream.
    Beige,
    /// Saturated accent colours.
    Accent,
    /// Wood browns.
    Wood,
}

impl Palette {
    /// A random colour of this family (linear RGB).
    pub fn sample(self, rng: &mut Rng) -> Rgb {
        let jitter = |rng: &mut Rng, c: [u8; 3], amount: f64| {
            let k = rng.uniform(1.0 - amount, 1.0 + amount);
            rgb8(
                (f64::from(c[0]) * k).min(255.0) as u8,
                (f64::from(c[1]) * k).min(255.0) as u8,
                (f64::from(c[2]) * k).min(255.0) as u8,
            )
        };
        match self {
            Palette::Black => {
                let c = *rng.pick(&[[20, 20, 22], [28, 28, 30], [35, 33, 32], [24, 26, 32]]);
                jitter(rng, c, 0.25)
            }
            Palette::DarkGrey => {
                let c = *rng.pick(&[[60, 60, 62], [70, 68, 66], [55, 58, 64], [80, 80, 80]]);
                jitter(rng, c, 0.15)
            }
            Palette::Grey => {
                let c = *rng.pick(&[[120, 120, 122], [140, 138, 135], [105, 110, 118]]);
                jitter(rng, c, 0.12)
            }
            Palette::Silver => {
                let c = *rng.pick(&[[180, 182, 186], [196, 196, 196], [170, 174, 180]]);
                jitter(rng, c, 0.06)
            }
            Palette::White => {
                let c = *rng.pick(&[[235, 235, 232], [245, 244, 240], [225, 228, 232], [238, 232, 222]]);
                jitter(rng, c, 0.03)
            }
            Palette::Beige => {
                let c = *rng.pick(&[[214, 200, 172], [200, 190, 170], [222, 210, 190]]);
                jitter(rng, c, 0.05)
            }
            Palette::Accent => {
                let c = *rng.pick(&[
                    [200, 40, 40],
                    [40, 90, 200],
                    [230, 170, 30],
                    [40, 150, 70],
                    [120, 60, 160],
                    [230, 110, 30],
                    [30, 150, 170],
                ]);
                jitter(rng, c, 0.1)
            }
            Palette::Wood => {
                let c = *rng.pick(&[
                    [150, 100, 60],
                    [120, 80, 50],
                    [180, 130, 85],
                    [95, 60, 40],
                    [200, 160, 110],
                ]);
                jitter(rng, c, 0.1)
            }
        }
    }
}

/// A plastic-like material: mostly plain, sometimes speckled or slightly noisy.
pub fn sample_plastic(rng: &mut Rng, name: &str, palette: Palette) -> Material {
    let base = palette.sample(rng);
    let roll = rng.unit();
    let albedo = if roll < 0.55 {
        Texture::Plain { color: base }
    } else if roll < 0.8 {
        let shade = rng.uniform_f32(0.75, 0.92);
        Texture::Noise {
            color_a: base,
            color_b: base.map(|v| v * shade),
            scale_m: rng.uniform_f32(0.002, 0.01),
            octaves: 2,
        }
    } else {
        let fleck = if rng.chance(0.5) {
            base.map(|v| (v * 1.8 + 0.05).min(1.0))
        } else {
            base.map(|v| v * 0.4)
        };
        Texture::Speckle {
            base,
            fleck,
            cell_m: rng.uniform_f32(0.0015, 0.004),
            density: rng.uniform_f32(0.05, 0.2),
        }
    };
    Material {
        name: name.to_string(),
        albedo,
    }
}
