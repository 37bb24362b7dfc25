//! Procedural model aeroplanes: a lofted fuselage (rounded nose, tapering,
//! up-swept tail), swept and tapered aerofoil wings with dihedral, a
//! tailplane, a fin, and optionally two or four engine nacelles.

use glam::{Vec3, vec3};
use serde::{Deserialize, Serialize};

use super::material::{Material, Palette, Texture, sample_plastic};
use crate::geometry::{Mesh, shapes};
use crate::random::Rng;

/// Everything that determines one model-plane instance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaneParams {
    /// Wing span (metres).
    pub span_m: f32,
    /// Fuselage length (metres).
    pub length_m: f32,
    /// Fuselage radius (metres).
    pub fuselage_radius_m: f32,
    /// Share of the length that is nose taper.
    pub nose_frac: f32,
    /// Share of the length that is tail taper.
    pub tail_frac: f32,
    /// Height of the tail end above the fuselage axis, in fuselage radii.
    pub tail_upsweep: f32,
    /// Wing chord at the root (metres).
    pub wing_root_chord_m: f32,
    /// Tip chord / root chord.
    pub wing_taper: f32,
    /// Wing sweep back (degrees).
    pub wing_sweep_deg: f32,
    /// Wing dihedral (degrees).
    pub wing_dihedral_deg: f32,
    /// Leading edge of the wing root, as a fraction of the length from the nose.
    pub wing_x_frac: f32,
    /// Wing height on the fuselage in radii (-0.7 low wing .. 0.7 high wing).
    pub wing_z: f32,
    /// Wing thickness as a share of the chord.
    pub wing_thickness: f32,
    /// Tailplane span as a share of the wing span.
    pub tail_span_frac: f32,
    /// Tailplane sweep (degrees).
    pub tail_sweep_deg: f32,
    /// Fin height (metres).
    pub fin_height_m: f32,
    /// Fin sweep (degrees).
    pub fin_sweep_deg: f32,
    /// 0, 2 or 4 engine nacelles under the wings.
    pub engines: u32,
    /// Engine nacelle radius (metres).
    pub engine_radius_m: f32,
    /// Engine nacelle length (metres).
    pub engine_length_m: f32,
    /// Slots: 0 fuselage, 1 wings, 2 tail / accent, 3 engines.
    pub materials: Vec<Material>,
}

const SLOT_BODY: u16 = 0;
const SLOT_WING: u16 = 1;
const SLOT_TAIL: u16 = 2;
const SLOT_ENGINE: u16 = 3;

/// Draws parameters from the category's ranges.
pub fn sample(rng: &mut Rng) -> PlaneParams {
    let span_m = rng.uniform_f32(0.15, 0.40);
    // Longest side (length or span) within the category's 0.15-0.40 m.
    let length_m = (span_m * rng.uniform_f32(0.75, 1.2)).clamp(0.15, 0.40);
    let fuselage_radius_m = length_m * rng.uniform_f32(0.045, 0.075);
    let engines = *rng.pick(&[0u32, 2, 2, 2, 4]);
    let body_palette = *rng.pick(&[
        Palette::White,
        Palette::White,
        Palette::Silver,
        Palette::Grey,
        Palette::DarkGrey,
    ]);
    let mut body = sample_plastic(rng, "plane_fuselage", body_palette);
    if rng.chance(0.4) {
        // A cheat line along the windows.
        let base = body.mean_color();
        body.albedo = Texture::Band {
            color_a: base,
            color_b: Palette::Accent.sample(rng),
            axis: [0.0, 0.0, 1.0],
            offset_m: fuselage_radius_m * rng.uniform_f32(-0.2, 0.4),
            half_width_m: fuselage_radius_m * rng.uniform_f32(0.08, 0.2),
        };
    }
    let wing_palette = if rng.chance(0.7) { body_palette } else { Palette::Grey };
    let tail_palette = if rng.chance(0.5) { Palette::Accent } else { body_palette };
    let engine_palette = *rng.pick(&[Palette::Silver, Palette::Grey, Palette::DarkGrey, Palette::White]);
    let materials = vec![
        body,
        sample_plastic(rng, "plane_wings", wing_palette),
        sample_plastic(rng, "plane_tail", tail_palette),
        sample_plastic(rng, "plane_engines", engine_palette),
    ];
    PlaneParams {
        span_m,
        length_m,
        fuselage_radius_m,
        nose_frac: rng.uniform_f32(0.10, 0.18),
        tail_frac: rng.uniform_f32(0.25, 0.35),
        tail_upsweep: rng.uniform_f32(0.2, 0.7),
        wing_root_chord_m: length_m * rng.uniform_f32(0.16, 0.26),
        wing_taper: rng.uniform_f32(0.22, 0.55),
        wing_sweep_deg: rng.uniform_f32(0.0, 38.0),
        wing_dihedral_deg: rng.uniform_f32(0.0, 7.0),
        wing_x_frac: rng.uniform_f32(0.33, 0.48),
        wing_z: rng.uniform_f32(-0.7, 0.7),
        wing_thickness: rng.uniform_f32(0.08, 0.14),
        tail_span_frac: rng.uniform_f32(0.28, 0.42),
        tail_sweep_deg: rng.uniform_f32(15.0, 40.0),
        fin_height_m: fuselage_radius_m * rng.uniform_f32(2.0, 3.6),
        fin_sweep_deg: rng.uniform_f32(25.0, 50.0),
        engines,
        engine_radius_m: fuselage_radius_m * rng.uniform_f32(0.35, 0.55),
        engine_length_m: length_m * rng.uniform_f32(0.10, 0.16),
        materials,
    }
}

/// A lifting surface from root to tip: aerofoil sections in the x-z plane
/// (leading edge towards +x), stacked along `span_dir`.
#[allow(clippy::too_many_arguments)]
fn surface(
    root_le: Vec3,
    span_dir: Vec3,
    thickness_dir: Vec3,
    length: f32,
    root_chord: f32,
    tip_chord: f32,
    sweep_deg: f32,
    thickness: f32,
    slot: u16,
) -> Mesh {
    let stations = 4;
    let rings: Vec<Vec<Vec3>> = (0..=stations)
        .map(|i| {
            let s = i as f32 / stations as f32;
            let chord = root_chord + (tip_chord - root_chord) * s;
            let le = root_le + span_dir * (s * length) - Vec3::X * (s * length * sweep_deg.to_radians().tan());
            shapes::aerofoil(chord, thickness, 12)
                .into_iter()
                .map(|q| le - Vec3::X * q.x + thickness_dir * q.y)
                .collect()
        })
        .collect();
    shapes::loft(&rings, shapes::Caps::END, true, slot)
}

/// Builds the plane: nose towards +x, span along y, resting on the table
/// (lowest point at z = 0), centred in x-y.
pub fn build(p: &PlaneParams) -> Mesh {
    let (len, r) = (p.length_m, p.fuselage_radius_m);
    let n_ring = 18;
    // Fuselage stations from the nose (x = len) back to the tail (x = 0).
    let stations = 28;
    let mut rings = Vec::with_capacity(stations + 1);
    for i in 0..=stations {
        let s = i as f32 / stations as f32; // 0 nose .. 1 tail
        let (radius, z_axis) = if s < p.nose_frac {
            let u = s / p.nose_frac;
            (r * (1.0 - (1.0 - u) * (1.0 - u)).sqrt().max(0.05), 0.0)
        } else if s > 1.0 - p.tail_frac {
            let u = (s - (1.0 - p.tail_frac)) / p.tail_frac;
            (r * (1.0 - 0.8 * u), p.tail_upsweep * r * u * u)
        } else {
            (r, 0.0)
        };
        let x = len * (1.0 - s);
        rings.push(
            shapes::ellipse(radius, radius * 1.06, n_ring)
                .into_iter()
                .map(|q| vec3(x, q.x, q.y + z_axis))
                .collect::<Vec<_>>(),
        );
    }
    let mut mesh = shapes::loft(&rings, shapes::Caps::BOTH, true, SLOT_BODY);

    let half_span = 0.5 * p.span_m;
    let root_le = vec3(len * (1.0 - p.wing_x_frac), 0.0, p.wing_z * r);
    let dihedral = p.wing_dihedral_deg.to_radians();
    for side in [1.0f32, -1.0] {
        let span_dir = vec3(0.0, side * dihedral.cos(), dihedral.sin());
        let thick_dir = vec3(0.0, -side * dihedral.sin(), dihedral.cos());
        mesh.append(&surface(
            root_le,
            span_dir,
            thick_dir,
            half_span / dihedral.cos(),
            p.wing_root_chord_m,
            p.wing_root_chord_m * p.wing_taper,
            p.wing_sweep_deg,
            p.wing_thickness,
            SLOT_WING,
        ));
        // Tailplane.
        let tail_root_chord = 0.45 * p.wing_root_chord_m;
        let tail_le = vec3(0.08 * len + tail_root_chord, 0.0, 0.7 * p.tail_upsweep * r);
        mesh.append(&surface(
            tail_le,
            vec3(0.0, side, 0.0),
            Vec3::Z,
            p.tail_span_frac * half_span,
            tail_root_chord,
            0.5 * tail_root_chord,
            p.tail_sweep_deg,
            0.09,
            SLOT_TAIL,
        ));
    }
    // Fin.
    let fin_chord = 0.55 * p.wing_root_chord_m;
    mesh.append(&surface(
        vec3(0.02 * len + fin_chord, 0.0, p.tail_upsweep * r * 0.8),
        Vec3::Z,
        Vec3::Y,
        p.fin_height_m,
        fin_chord,
        0.45 * fin_chord,
        p.fin_sweep_deg,
        0.09,
        SLOT_TAIL,
    ));
    // Engines under the wings, on the wing's leading-edge line.
    let sweep = p.wing_sweep_deg.to_radians().tan();
    let positions: &[f32] = match p.engines {
        2 => &[0.32],
        4 => &[0.28, 0.55],
        _ => &[],
    };
    for &f in positions {
        for side in [1.0f32, -1.0] {
            let y = side * f * half_span;
            let z_wing = root_le.z + f * half_span * dihedral.tan();
            let x_front = root_le.x - f * half_span * sweep + 0.35 * p.engine_length_m;
            let er = p.engine_radius_m;
            let rings: Vec<Vec<Vec3>> = [(0.0, 0.9), (0.15, 1.0), (0.8, 0.95), (1.0, 0.7)]
                .iter()
                .map(|&(s, k)| {
                    shapes::ellipse(er * k, er * k, 14)
                        .into_iter()
                        .map(|q| vec3(x_front - s * p.engine_length_m, y + q.x, z_wing - 1.05 * er + q.y))
                        .collect()
                })
                .collect();
            mesh.append(&shapes::loft(&rings, shapes::Caps::BOTH, true, SLOT_ENGINE));
        }
    }
    mesh
}
