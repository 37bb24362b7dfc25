//! Procedural remote controls: a rounded, optionally tapered body with a
//! bevelled top edge, and raised buttons laid out from the top down: power
//! button, a row of function buttons, a direction pad, volume/channel
//! rockers and a number grid, each present or not per instance.

use glam::{Vec2, vec2};
use serde::{Deserialize, Serialize};

use super::material::{Material, Palette, sample_plastic};
use crate::geometry::{Mesh, shapes};
use crate::random::Rng;

/// Everything that determines one remote-control instance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RemoteParams {
    /// Body length (metres).
    pub length_m: f32,
    /// Body width (metres).
    pub width_m: f32,
    /// Body thickness (metres).
    pub thickness_m: f32,
    /// Width at the bottom end relative to the top end.
    pub taper: f32,
    /// Corner radius as a fraction of the width.
    pub corner_frac: f32,
    /// Bevel of the body's edge (metres).
    pub bevel_m: f32,
    /// Radius (or half side) of a button (metres).
    pub button_radius_m: f32,
    /// Height of a button above the face (metres).
    pub button_height_m: f32,
    /// Round buttons, or square ones.
    pub round_buttons: bool,
    /// Buttons in the row under the power button (0 = none).
    pub function_buttons: u32,
    /// Whether it has a d-pad.
    pub dpad: bool,
    /// Pairs of rocker buttons beside / under the d-pad (0..=2).
    pub rockers: u32,
    /// Rows of the 3-column number grid (0 = none).
    pub number_rows: u32,
    /// Slots: 0 body, 1 buttons, 2 power / accent, 3 d-pad.
    pub materials: Vec<Material>,
}

const SLOT_BODY: u16 = 0;
const SLOT_BUTTON: u16 = 1;
const SLOT_ACCENT: u16 = 2;
const SLOT_DPAD: u16 = 3;

/// Draws parameters from the category's ranges.
pub fn sample(rng: &mut Rng) -> RemoteParams {
    let length_m = rng.uniform_f32(0.15, 0.25);
    let width_m = rng.uniform_f32(0.038, 0.060) * (length_m / 0.2).powf(0.3);
    let body_palette = *rng.pick(&[
        Palette::Black,
        Palette::Black,
        Palette::DarkGrey,
        Palette::Grey,
        Palette::Silver,
        Palette::White,
    ]);
    let button_palette = if rng.chance(0.5) {
        body_palette
    } else {
        *rng.pick(&[
            Palette::Grey,
            Palette::DarkGrey,
            Palette::White,
            Palette::Black,
            Palette::Silver,
        ])
    };
    let power_palette = if rng.chance(0.7) {
        Palette::Accent
    } else {
        Palette::Grey
    };
    let dpad_palette = if rng.chance(0.5) {
        button_palette
    } else {
        Palette::Silver
    };
    let materials = vec![
        sample_plastic(rng, "remote_body", body_palette),
        sample_plastic(rng, "remote_buttons", button_palette),
        sample_plastic(rng, "remote_power", power_palette),
        sample_plastic(rng, "remote_dpad", dpad_palette),
    ];
    RemoteParams {
        length_m,
        width_m,
        thickness_m: rng.uniform_f32(0.014, 0.028),
        taper: rng.uniform_f32(0.78, 1.08),
        corner_frac: rng.uniform_f32(0.15, 0.5),
        bevel_m: rng.uniform_f32(0.002, 0.006),
        button_radius_m: rng.uniform_f32(0.0035, 0.0055),
        button_height_m: rng.uniform_f32(0.0012, 0.003),
        round_buttons: rng.chance(0.6),
        function_buttons: rng.range_inclusive(0, 4) as u32,
        dpad: rng.chance(0.75),
        rockers: rng.range_inclusive(0, 2) as u32,
        number_rows: if rng.chance(0.75) {
            rng.range_inclusive(3, 4) as u32
        } else {
            0
        },
        materials,
    }
}

/// Builds the remote: centred in x-y, bottom at z = 0, length along y (top at +y).
pub fn build(p: &RemoteParams) -> Mesh {
    let (len, w, t) = (p.length_m, p.width_m, p.thickness_m);
    // Width scale along the body: 1 at the top end, `taper` at the bottom end.
    let width_at = |y: f32| 1.0 + (p.taper - 1.0) * (0.5 - y / len).clamp(0.0, 1.0);
    let outline = |inset: f32| -> Vec<Vec2> {
        shapes::rounded_rect(w - 2.0 * inset, len - 2.0 * inset, p.corner_frac * w - inset, 6)
            .into_iter()
            .map(|q| vec2(q.x * width_at(q.y), q.y))
            .collect()
    };
    let bevel = p.bevel_m.min(0.45 * t).min(0.2 * w);
    let mut levels = vec![(outline(0.0), 0.0), (outline(0.0), t - bevel)];
    for s in 1..=4 {
        let a = s as f32 / 4.0 * std::f32::consts::FRAC_PI_2;
        levels.push((outline(bevel * (1.0 - a.cos())), t - bevel + bevel * a.sin()));
    }
    let mut mesh = shapes::stack(&levels, false, true, SLOT_BODY);

    let r = p.button_radius_m;
    let top_z = t;
    let button = |mesh: &mut Mesh, c: Vec2, half: Vec2, height: f32, slot: u16, round: bool| {
        let base: Vec<Vec2> = if round {
            shapes::ellipse(half.x, half.y, 16)
        } else {
            shapes::rounded_rect(2.0 * half.x, 2.0 * half.y, 0.4 * half.x.min(half.y), 3)
        };
        let top: Vec<Vec2> = base.iter().map(|q| *q * 0.85).collect();
        let at = |pts: &[Vec2]| pts.iter().map(|q| *q + c).collect::<Vec<_>>();
        let levels = vec![
            (at(&base), top_z - 0.0008),
            (at(&base), top_z + 0.6 * height),
            (at(&top), top_z + height),
        ];
        mesh.append(&shapes::stack(&levels, false, true, slot));
    };

    // Lay sections out from the top end down; stop when the body is full.
    let margin = 0.12 * w + r;
    let mut y = 0.5 * len - margin;
    let bottom = -0.5 * len + margin;
    let usable_w = |y: f32| w * width_at(y) - 2.0 * (0.1 * w + r);
    // Power button near the top corner.
    button(
        &mut mesh,
        vec2(0.25 * w, y - r),
        Vec2::splat(r),
        p.button_height_m,
        SLOT_ACCENT,
        true,
    );
    y -= 2.0 * r + 0.006;
    if p.function_buttons > 0 && y - 2.0 * r > bottom {
        let n = p.function_buttons;
        let span = usable_w(y);
        for i in 0..n {
            let x = if n == 1 {
                0.0
            } else {
                -0.5 * span + span * i as f32 / (n - 1) as f32
            };
            button(
                &mut mesh,
                vec2(x, y - 0.6 * r),
                vec2(0.9 * r, 0.6 * r),
                p.button_height_m,
                SLOT_BUTTON,
                false,
            );
        }
        y -= 1.2 * r + 0.008;
    }
    if p.dpad {
        let dr = (0.36 * w * width_at(y)).min(0.025);
        if y - 2.0 * dr > bottom {
            let c = vec2(0.0, y - dr);
            button(&mut mesh, c, Vec2::splat(dr), 0.6 * p.button_height_m, SLOT_DPAD, true);
            let cr = 0.38 * dr;
            let centre: Vec<Vec2> = shapes::ellipse(cr, cr, 16).into_iter().map(|q| q + c).collect();
            let z0 = top_z + 0.6 * p.button_height_m;
            let levels = vec![(centre.clone(), z0 - 0.0005), (centre, z0 + p.button_height_m)];
            mesh.append(&shapes::stack(&levels, false, false, SLOT_BUTTON));
            y -= 2.0 * dr + 0.007;
        }
    }
    if p.rockers > 0 {
        let rh = 0.011 + 0.2 * r;
        if y - 2.0 * rh > bottom {
            let span = usable_w(y);
            let xs: &[f32] = if p.rockers == 1 { &[0.0] } else { &[-0.35, 0.35] };
            for &fx in xs {
                button(
                    &mut mesh,
                    vec2(fx * span, y - rh),
                    vec2(0.7 * r, rh),
                    p.button_height_m,
                    SLOT_BUTTON,
                    false,
                );
            }
            y -= 2.0 * rh + 0.007;
        }
    }
    for _ in 0..p.number_rows {
        if y - 2.0 * r < bottom {
            break;
        }
        let span = usable_w(y).min(6.0 * r + 0.012);
        for i in 0..3 {
            let x = -0.5 * span + 0.5 * span * i as f32;
            button(
                &mut mesh,
                vec2(x, y - r),
                Vec2::splat(r),
                p.button_height_m,
                SLOT_BUTTON,
                p.round_buttons,
            );
        }
        y -= 2.0 * r + 0.005;
    }
    mesh
}
