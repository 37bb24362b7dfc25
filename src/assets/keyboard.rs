//! Procedural computer keyboards: a bevelled body (optionally a wedge and a
//! raised rim around the key field) and every key cap as its own raised,
//! tapered solid, laid out from real ANSI layouts (full size, tenkeyless,
//! 75 %, 60 %) with sculpted or low-profile chiclet caps.

use glam::{Vec3, vec2};
use serde::{Deserialize, Serialize};

use super::material::{Material, Palette, sample_plastic};
use crate::geometry::{Mesh, shapes};
use crate::random::Rng;

/// A keyboard layout (ANSI), from the full 104 keys down to 60 %.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KeyboardLayout {
    /// Full size with number pad.
    Full,
    /// Without the number pad.
    Tenkeyless,
    /// 75 %: function row, no navigation cluster or number pad.
    Compact75,
    /// 60 %: no function row either.
    Compact60,
}

/// The shape of the key caps.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KeyStyle {
    /// Tapered, sculpted caps.
    Sculpted,
    /// Flat, low chiclet caps.
    Chiclet,
}

/// Everything that determines one keyboard instance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeyboardParams {
    /// The key layout.
    pub layout: KeyboardLayout,
    /// The key-cap style.
    pub key_style: KeyStyle,
    /// Distance between key centres (one "unit").
    pub key_pitch_m: f32,
    /// Gap between neighbouring caps at their base.
    pub key_gap_m: f32,
    /// Body beyond the key field: left, right, front, back.
    pub margin_m: [f32; 4],
    /// Body height at the front edge.
    pub body_height_m: f32,
    /// Extra height at the back as a fraction of the front height.
    pub wedge: f32,
    /// Corner radius of the body (metres).
    pub body_corner_m: f32,
    /// Bevel of the body's top edge (metres).
    pub body_bevel_m: f32,
    /// Height of a rim around the key field (0: floating keys).
    pub rim_height_m: f32,
    /// Height of a key cap above the deck (metres).
    pub key_height_m: f32,
    /// Fraction by which a cap's top is smaller than its base.
    pub key_taper: f32,
    /// Esc, Enter and Space in the accent material.
    pub accents: bool,
    /// Slots: 0 body, 1 keys, 2 accent keys.
    pub materials: Vec<Material>,
}

const SLOT_BODY: u16 = 0;
const SLOT_KEYS: u16 = 1;
const SLOT_ACCENT: u16 = 2;

/// A key in layout units: x from the left, y from the back row, width, depth.
#[derive(Clone, Copy, Debug)]
struct Key {
    x: f32,
    y: f32,
    w: f32,
    h: f32,
    accent: bool,
}

fn row(keys: &mut Vec<Key>, y: f32, mut x: f32, widths: &[f32], accent_at: &[usize]) -> f32 {
    for (i, &w) in widths.iter().enumerate() {
        keys.push(Key {
            x,
            y,
            w,
            h: 1.0,
            accent: accent_at.contains(&i),
        });
        x += w;
    }
    x
}

/// The key positions of a layout, in units.
fn layout_keys(layout: KeyboardLayout) -> Vec<Key> {
    let mut keys = Vec::new();
    let ones = |n: usize| vec![1.0f32; n];
    let has_frow = layout != KeyboardLayout::Compact60;
    let y0 = if has_frow { 1.25 } else { 0.0 };
    if has_frow {
        if layout == KeyboardLayout::Compact75 {
            row(&mut keys, 0.0, 0.0, &ones(16), &[0]);
        } else {
            keys.push(Key {
                x: 0.0,
                y: 0.0,
                w: 1.0,
                h: 1.0,
                accent: true,
            });
            for (start, n) in [(2.0, 4), (6.5, 4), (11.0, 4)] {
                row(&mut keys, 0.0, start, &ones(n), &[]);
            }
        }
    }
    // Main block (15 units wide).
    let mut r1 = ones(13);
    r1.push(2.0);
    row(&mut keys, y0, 0.0, &r1, &[]);
    let mut r2 = vec![1.5];
    r2.extend(ones(12));
    r2.push(1.5);
    row(&mut keys, y0 + 1.0, 0.0, &r2, &[]);
    let mut r3 = vec![1.75];
    r3.extend(ones(11));
    r3.push(2.25);
    row(&mut keys, y0 + 2.0, 0.0, &r3, &[12]);
    let compact75 = layout == KeyboardLayout::Compact75;
    let mut r4 = vec![2.25];
    r4.extend(ones(10));
    r4.push(if compact75 { 1.75 } else { 2.75 });
    row(&mut keys, y0 + 3.0, 0.0, &r4, &[]);
    let r5: Vec<f32> = if compact75 {
        vec![1.25, 1.25, 1.25, 6.25, 1.0, 1.0, 1.0]
    } else {
        vec![1.25, 1.25, 1.25, 6.25, 1.25, 1.25, 1.25, 1.25]
    };
    row(&mut keys, y0 + 4.0, 0.0, &r5, &[3]);
    match layout {
        KeyboardLayout::Compact75 => {
            // A column of navigation keys and tucked-in arrows.
            for r in 0..4 {
                row(&mut keys, y0 + r as f32, 15.0, &[1.0], &[]);
            }
            row(&mut keys, y0 + 3.0, 14.0, &[1.0], &[]);
            row(&mut keys, y0 + 4.0, 13.0, &ones(3), &[]);
        }
        KeyboardLayout::Full | KeyboardLayout::Tenkeyless => {
            let nav = 15.25;
            row(&mut keys, 0.0, nav, &ones(3), &[]);
            row(&mut keys, y0, nav, &ones(3), &[]);
            row(&mut keys, y0 + 1.0, nav, &ones(3), &[]);
            row(&mut keys, y0 + 3.0, nav + 1.0, &[1.0], &[]);
            row(&mut keys, y0 + 4.0, nav, &ones(3), &[]);
            if layout == KeyboardLayout::Full {
                let pad = 18.5;
                row(&mut keys, y0, pad, &ones(4), &[]);
                row(&mut keys, y0 + 1.0, pad, &ones(3), &[]);
                row(&mut keys, y0 + 2.0, pad, &ones(3), &[]);
                row(&mut keys, y0 + 3.0, pad, &ones(3), &[]);
                row(&mut keys, y0 + 4.0, pad, &[2.0, 1.0], &[]);
                for (yy, accent) in [(y0 + 1.0, false), (y0 + 3.0, true)] {
                    keys.push(Key {
                        x: pad + 3.0,
                        y: yy,
                        w: 1.0,
                        h: 2.0,
                        accent,
                    });
                }
            }
        }
        KeyboardLayout::Compact60 => {}
    }
    keys
}

/// Width and depth of the key field in units.
fn layout_extent(keys: &[Key]) -> (f32, f32) {
    keys.iter()
        .fold((0.0f32, 0.0f32), |(w, h), k| (w.max(k.x + k.w), h.max(k.y + k.h)))
}

/// Samples a keyboard whose overall length lies in the category's size range.
pub fn sample(rng: &mut Rng) -> KeyboardParams {
    let layout = *rng.pick(&[
        KeyboardLayout::Full,
        KeyboardLayout::Full,
        KeyboardLayout::Tenkeyless,
        KeyboardLayout::Compact75,
        KeyboardLayout::Compact60,
    ]);
    let key_style = if rng.chance(0.6) {
        KeyStyle::Sculpted
    } else {
        KeyStyle::Chiclet
    };
    let (units_w, _) = layout_extent(&layout_keys(layout));
    let slim = rng.chance(0.5);
    let side = if slim {
        rng.uniform_f32(0.004, 0.010)
    } else {
        rng.uniform_f32(0.010, 0.025)
    };
    let margin_m = [
        side,
        side * rng.uniform_f32(0.9, 1.2),
        rng.uniform_f32(0.006, 0.03),
        rng.uniform_f32(0.008, 0.035),
    ];
    // Pitch so that the total length falls in 0.30-0.45 m.
    let target_len = match layout {
        KeyboardLayout::Full => rng.uniform_f32(0.41, 0.45),
        KeyboardLayout::Tenkeyless => rng.uniform_f32(0.35, 0.39),
        KeyboardLayout::Compact75 => rng.uniform_f32(0.31, 0.34),
        KeyboardLayout::Compact60 => rng.uniform_f32(0.30, 0.32),
    };
    let key_pitch_m = ((target_len - margin_m[0] - margin_m[1]) / units_w).clamp(0.0165, 0.0195);
    let (key_height_m, key_taper, key_gap_m) = match key_style {
        KeyStyle::Sculpted => (
            rng.uniform_f32(0.006, 0.010),
            rng.uniform_f32(0.12, 0.25),
            rng.uniform_f32(0.0008, 0.0015),
        ),
        KeyStyle::Chiclet => (
            rng.uniform_f32(0.002, 0.0035),
            rng.uniform_f32(0.02, 0.06),
            rng.uniform_f32(0.002, 0.0035),
        ),
    };
    let dark_body = rng.chance(0.6);
    let body_palette = if dark_body {
        *rng.pick(&[Palette::Black, Palette::Black, Palette::DarkGrey])
    } else {
        *rng.pick(&[Palette::Silver, Palette::White, Palette::Grey, Palette::Beige])
    };
    let key_palette = if rng.chance(0.7) {
        body_palette
    } else {
        *rng.pick(&[
            Palette::Black,
            Palette::White,
            Palette::Grey,
            Palette::DarkGrey,
            Palette::Beige,
        ])
    };
    let accent_palette = if rng.chance(0.5) {
        Palette::Accent
    } else {
        Palette::Grey
    };
    let materials = vec![
        sample_plastic(rng, "keyboard_body", body_palette),
        sample_plastic(rng, "keyboard_keys", key_palette),
        sample_plastic(rng, "keyboard_accent", accent_palette),
    ];
    KeyboardParams {
        layout,
        key_style,
        key_pitch_m,
        key_gap_m,
        margin_m,
        body_height_m: if slim {
            rng.uniform_f32(0.008, 0.014)
        } else {
            rng.uniform_f32(0.014, 0.024)
        },
        wedge: if rng.chance(0.5) {
            rng.uniform_f32(0.1, 0.6)
        } else {
            0.0
        },
        body_corner_m: rng.uniform_f32(0.002, 0.012),
        body_bevel_m: rng.uniform_f32(0.001, 0.004),
        rim_height_m: if key_style == KeyStyle::Sculpted && rng.chance(0.4) {
            rng.uniform_f32(0.002, 0.005)
        } else {
            0.0
        },
        key_height_m,
        key_taper,
        accents: rng.chance(0.3),
        materials,
    }
}

/// Builds the keyboard mesh: centred in x-y, bottom at z = 0, length along x.
pub fn build(p: &KeyboardParams) -> Mesh {
    let keys = layout_keys(p.layout);
    let (units_w, units_h) = layout_extent(&keys);
    let u = p.key_pitch_m;
    let field_w = units_w * u;
    let field_h = units_h * u;
    let [ml, mr, mf, mb] = p.margin_m;
    let body_w = field_w + ml + mr;
    let body_d = field_h + mf + mb;
    // Key field origin (top-left = back-left corner) in body-centred coordinates.
    let x0 = -0.5 * body_w + ml;
    let y_back = 0.5 * body_d - mb;

    let mut mesh = Mesh::default();
    let outline =
        |inset: f32| shapes::rounded_rect(body_w - 2.0 * inset, body_d - 2.0 * inset, p.body_corner_m - inset, 4);
    let top = p.body_height_m;
    let bevel = p.body_bevel_m.min(0.45 * top);
    let mut levels = vec![(outline(0.0), 0.0), (outline(0.0), top - bevel)];
    for s in 1..=3 {
        let a = s as f32 / 3.0 * std::f32::consts::FRAC_PI_2;
        levels.push((outline(bevel * (1.0 - a.cos())), top - bevel + bevel * a.sin()));
    }
    mesh.append(&shapes::stack(&levels, false, true, SLOT_BODY));

    if p.rim_height_m > 0.0 {
        // A raised frame around the key field.
        let t = 0.6 * ml.min(mr).min(mf).min(mb).max(0.004);
        let (fx0, fx1) = (x0 - 0.5 * t, x0 + field_w + 0.5 * t);
        let (fy0, fy1) = (y_back - field_h - 0.5 * t, y_back + 0.5 * t);
        let z1 = top + p.rim_height_m;
        for (min, max) in [
            (
                Vec3::new(fx0 - 0.5 * t, fy0 - 0.5 * t, top - 0.001),
                Vec3::new(fx1 + 0.5 * t, fy0 + 0.5 * t, z1),
            ),
            (
                Vec3::new(fx0 - 0.5 * t, fy1 - 0.5 * t, top - 0.001),
                Vec3::new(fx1 + 0.5 * t, fy1 + 0.5 * t, z1),
            ),
            (
                Vec3::new(fx0 - 0.5 * t, fy0 + 0.5 * t, top - 0.001),
                Vec3::new(fx0 + 0.5 * t, fy1 - 0.5 * t, z1),
            ),
            (
                Vec3::new(fx1 - 0.5 * t, fy0 + 0.5 * t, top - 0.001),
                Vec3::new(fx1 + 0.5 * t, fy1 - 0.5 * t, z1),
            ),
        ] {
            mesh.append(&shapes::cuboid(min, max, SLOT_BODY));
        }
    }

    let corner = match p.key_style {
        KeyStyle::Sculpted => 0.0015,
        KeyStyle::Chiclet => 0.0012,
    };
    for k in &keys {
        let w = k.w * u - p.key_gap_m;
        let d = k.h * u - p.key_gap_m;
        let cx = x0 + (k.x + 0.5 * k.w) * u;
        let cy = y_back - (k.y + 0.5 * k.h) * u;
        let inset = p.key_taper * u.min(w).min(d) * 0.5;
        let base = shapes::rounded_rect(w, d, corner, 2);
        let cap_top = shapes::rounded_rect(w - 2.0 * inset, d - 2.0 * inset, corner, 2);
        // Sculpted caps lean back a little, as real profiles do.
        let lean = if p.key_style == KeyStyle::Sculpted {
            0.15 * inset
        } else {
            0.0
        };
        let shift = |pts: Vec<glam::Vec2>, dy: f32| -> Vec<glam::Vec2> {
            pts.into_iter().map(|q| q + vec2(cx, cy + dy)).collect()
        };
        let z_base = top - 0.0005;
        let levels = vec![(shift(base, 0.0), z_base), (shift(cap_top, lean), top + p.key_height_m)];
        let slot = if p.accents && k.accent { SLOT_ACCENT } else { SLOT_KEYS };
        mesh.append(&shapes::stack(&levels, false, false, slot));
    }

    if p.wedge > 0.0 {
        // Heights grow linearly from front to back; the bottom stays on the table.
        let y_front = -0.5 * body_d;
        for pos in &mut mesh.positions {
            pos.z *= 1.0 + p.wedge * (pos.y - y_front) / body_d;
        }
        // Shared vertices exist only where the surface is meant to be smooth,
        // so re-averaging keeps flat faces flat.
        mesh.compute_smooth_normals();
    }
    mesh
}
