//! The `#[repr(C)]` layouts shared with `shaders/trace.wgsl`, and the
//! shader's constants generated from Rust (a prelude prepended to the WGSL
//! at shader creation), so the two cannot drift apart: the field names are
//! the shader's, and a test reads the sizes and offsets of the shader's
//! structs from naga's parsed module and compares them with these.

use crate::assets::{Finish, Texture};
use crate::classes::NO_LABEL;
use crate::render::cpu::{HIT_NONE, HIT_TABLE};
use crate::render::integrator::{DIMS_PER_SAMPLE, PATH_SALT, ROULETTE_AFTER};
use crate::render::shade::SHADOW_EPSILON_M;

/// The WGSL sources as written (they use the prelude's constants): the
/// tracer, then the path integrator, compiled as one module.
const SHADER_FILES: [&str; 2] = [
    include_str!("../../../shaders/trace.wgsl"),
    include_str!("../../../shaders/path.wgsl"),
];

/// Most lights the shader's uniform holds.
pub const MAX_LIGHTS: usize = 8;

/// Most area lights the path integrator's uniform holds.
pub const MAX_AREA_LIGHTS: usize = 8;

/// `PathInfo.config.y` of each environment model (`ENV_*` in the shader).
pub(super) const ENV_UNIFORM: u32 = 0;
pub(super) const ENV_GRADIENT: u32 = 1;
pub(super) const ENV_IMAGE: u32 = 2;

/// Which procedural texture a material's parameters describe
/// (`Material.kind` in the shader; `TEXTURE_*` there).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum TextureKind {
    /// One colour.
    Plain = 0,
    /// Fractal value noise between two colours.
    Noise = 1,
    /// A checkerboard.
    Checker = 2,
    /// Wood rings.
    Wood = 3,
    /// Flecks on a base colour.
    Speckle = 4,
    /// A stripe along an axis.
    Band = 5,
}

impl TextureKind {
    const ALL: [TextureKind; 6] = [
        TextureKind::Plain,
        TextureKind::Noise,
        TextureKind::Checker,
        TextureKind::Wood,
        TextureKind::Speckle,
        TextureKind::Band,
    ];

    fn constant_name(self) -> &'static str {
        match self {
            TextureKind::Plain => "TEXTURE_PLAIN",
            TextureKind::Noise => "TEXTURE_NOISE",
            TextureKind::Checker => "TEXTURE_CHECKER",
            TextureKind::Wood => "TEXTURE_WOOD",
            TextureKind::Speckle => "TEXTURE_SPECKLE",
            TextureKind::Band => "TEXTURE_BAND",
        }
    }
}

/// The constants the shader shares with the CPU tracer, as WGSL.
pub fn shader_prelude() -> String {
    let mut s = String::from("// Generated from Rust (src/render/gpu/layout.rs); do not edit.\n");
    s += &format!("const HIT_TABLE: u32 = {HIT_TABLE}u;\n");
    s += &format!("const HIT_NONE: u32 = {HIT_NONE}u;\n");
    s += &format!("const SHADOW_EPSILON_M: f32 = {SHADOW_EPSILON_M:?};\n");
    s += &format!("const NO_LABEL: u32 = {NO_LABEL}u;\n");
    s += &format!("const MAX_LIGHTS: u32 = {MAX_LIGHTS}u;\n");
    for kind in TextureKind::ALL {
        s += &format!("const {}: u32 = {}u;\n", kind.constant_name(), kind as u32);
    }
    s += &format!("const MAX_AREA_LIGHTS: u32 = {MAX_AREA_LIGHTS}u;\n");
    s += &format!("const PATH_SALT: u32 = {PATH_SALT}u;\n");
    s += &format!("const DIMS_PER_SAMPLE: u32 = {DIMS_PER_SAMPLE}u;\n");
    s += &format!("const ROULETTE_AFTER: u32 = {ROULETTE_AFTER}u;\n");
    s += &format!("const ENV_UNIFORM: u32 = {ENV_UNIFORM}u;\n");
    s += &format!("const ENV_GRADIENT: u32 = {ENV_GRADIENT}u;\n");
    s += &format!("const ENV_IMAGE: u32 = {ENV_IMAGE}u;\n");
    s
}

/// The shader as compiled: the prelude, then `shaders/trace.wgsl` and
/// `shaders/path.wgsl`.
pub fn shader_source() -> String {
    shader_prelude() + &SHADER_FILES.concat()
}

/// A triangle: v0 and its edges (w unused); also a triangle's three vertex
/// normals (`TriNormals`, the same layout).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct GpuTri {
    pub v0: [f32; 4],
    pub e1: [f32; 4],
    pub e2: [f32; 4],
}

/// An object: world-to-local as three affine rows; class and instance id.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct GpuObject {
    pub r0: [f32; 4],
    pub r1: [f32; 4],
    pub r2: [f32; 4],
    /// x: class id, y: instance id.
    pub ids: [u32; 4],
}

/// A material's procedural texture (see `albedo` in trace.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct GpuMaterial {
    /// The first (or only) colour, linear RGB.
    pub color_a: [f32; 3],
    pub pad_a: f32,
    /// The second colour.
    pub color_b: [f32; 3],
    /// The texture's length scale: noise scale, checker square, ring
    /// spacing or fleck cell (metres).
    pub scale_m: f32,
    /// Band: the axis the stripe is measured along, and its offset.
    pub band_axis: [f32; 3],
    pub band_offset_m: f32,
    /// Wood: ring distortion; speckle: fleck density; band: half width (m).
    pub amount: f32,
    /// The finish the path integrator shades with (see [`Finish`]).
    pub roughness: f32,
    pub metalness: f32,
    pub specular: f32,
    /// A [`TextureKind`].
    pub kind: u32,
    /// Noise: octaves; wood: seed.
    pub kind_param: u32,
    pub pad_c: [u32; 2],
}

impl GpuMaterial {
    pub(super) fn new(t: &Texture, finish: &Finish) -> GpuMaterial {
        let mut m = GpuMaterial {
            roughness: finish.roughness,
            metalness: finish.metalness,
            specular: finish.specular,
            ..GpuMaterial::default()
        };
        match t {
            Texture::Plain { color } => {
                m.color_a = *color;
                m.kind = TextureKind::Plain as u32;
            }
            Texture::Noise {
                color_a,
                color_b,
                scale_m,
                octaves,
            } => {
                m.color_a = *color_a;
                m.color_b = *color_b;
                m.scale_m = *scale_m;
                m.kind = TextureKind::Noise as u32;
                m.kind_param = *octaves;
            }
            Texture::Checker {
                color_a,
                color_b,
                square_m,
            } => {
                m.color_a = *color_a;
                m.color_b = *color_b;
                m.scale_m = *square_m;
                m.kind = TextureKind::Checker as u32;
            }
            Texture::Wood {
                color_light,
                color_dark,
                ring_spacing_m,
                distortion,
                seed,
            } => {
                m.color_a = *color_light;
                m.color_b = *color_dark;
                m.scale_m = *ring_spacing_m;
                m.amount = *distortion;
                m.kind = TextureKind::Wood as u32;
                m.kind_param = *seed;
            }
            Texture::Speckle {
                base,
                fleck,
                cell_m,
                density,
            } => {
                m.color_a = *base;
                m.color_b = *fleck;
                m.scale_m = *cell_m;
                m.amount = *density;
                m.kind = TextureKind::Speckle as u32;
            }
            Texture::Band {
                color_a,
                color_b,
                axis,
                offset_m,
                half_width_m,
            } => {
                m.color_a = *color_a;
                m.color_b = *color_b;
                m.band_axis = *axis;
                m.band_offset_m = *offset_m;
                m.amount = *half_width_m;
                m.kind = TextureKind::Band as u32;
            }
        }
        m
    }
}

/// A directional light: direction towards the light and irradiance (w unused).
#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct GpuLight {
    pub dir: [f32; 4],
    pub irr: [f32; 4],
}

/// The scene uniform.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct GpuSceneInfo {
    /// Table centre x, y, half size, unused.
    pub table: [f32; 4],
    pub ambient: [f32; 4],
    pub background: [f32; 4],
    /// Lights, nodes, triangles, unused.
    pub counts: [u32; 4],
    pub lights: [GpuLight; MAX_LIGHTS],
}

/// One view's camera: the origin, the columns of T_world_camera's
/// rotation, intrinsics, and (width, height, spp, view index).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct GpuCamera {
    pub origin: [f32; 4],
    pub c0: [f32; 4],
    pub c1: [f32; 4],
    pub c2: [f32; 4],
    pub k: [f32; 4],
    pub dims: [u32; 4],
}

/// An area light (`AreaLight` in path.wgsl): centre, half edges, the
/// emitting side's unit normal with the area in w, and radiance.
#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct GpuAreaLight {
    pub center: [f32; 4],
    pub half_u: [f32; 4],
    pub half_v: [f32; 4],
    pub normal_area: [f32; 4],
    pub radiance: [f32; 4],
}

/// The path integrator's uniform (`PathInfo` in path.wgsl).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct GpuPathInfo {
    /// Area lights, an `ENV_*` kind, max bounces, 1 if the environment is black.
    pub config: [u32; 4],
    /// The sampling grid's rows and columns, the image's width and height.
    pub env_dims: [u32; 4],
    /// Offsets into the environment table: marginal cdf, conditional cdfs, texels.
    pub env_offsets: [u32; 4],
    /// Uniform radiance or zenith; w: the image's rotation about +z (rad).
    pub zenith: [f32; 4],
    pub horizon: [f32; 4],
    pub ground: [f32; 4],
    pub area: [GpuAreaLight; MAX_AREA_LIGHTS],
}

/// A dispatch's parameters (uniform).
#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct GpuParams {
    /// The orthographic grid: x of column 0, y of row 0, spacing, and the
    /// height rays start from (metres).
    pub x_min: f32,
    pub y_max: f32,
    pub cell_m: f32,
    pub z_top: f32,
    /// Grid vertices and RGB samples per vertex.
    pub rows: u32,
    pub cols: u32,
    pub spp: u32,
    /// The path integrator's samples in this dispatch: [first, end).
    pub first_sample: u32,
    /// The per-pixel sample hash's seed, and the views in this batch.
    pub sample_seed: u32,
    pub views: u32,
    pub end_sample: u32,
    pub pad_b: u32,
}

pub(super) fn vec4(v: glam::Vec3A, w: f32) -> [f32; 4] {
    [v.x, v.y, v.z, w]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// (field, offset) pairs of a WGSL struct, and its size.
    fn wgsl_struct(module: &naga::Module, name: &str) -> (Vec<(String, u32)>, u32) {
        let (_, ty) = module
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some(name))
            .unwrap_or_else(|| panic!("trace.wgsl has no struct {name}"));
        match &ty.inner {
            naga::TypeInner::Struct { members, span } => (
                members
                    .iter()
                    .map(|m| (m.name.clone().unwrap_or_default(), m.offset))
                    .collect(),
                *span,
            ),
            other => panic!("{name} is not a struct: {other:?}"),
        }
    }

    macro_rules! rust_struct {
        ($t:ty, [$($f:ident),* $(,)?]) => {
            (vec![$((stringify!($f).to_string(), std::mem::offset_of!($t, $f) as u32)),*], std::mem::size_of::<$t>() as u32)
        };
    }

    /// Every struct the Rust side uploads has the shader's field names,
    /// offsets and size, as naga lays the parsed shader out: a shader edit
    /// that moves a field fails here.
    #[test]
    fn layouts_match_the_shader() {
        let module = naga::front::wgsl::parse_str(&shader_source()).expect("the shader parses");
        let cases = [
            ("Tri", rust_struct!(GpuTri, [v0, e1, e2])),
            ("Object", rust_struct!(GpuObject, [r0, r1, r2, ids])),
            (
                "Material",
                rust_struct!(
                    GpuMaterial,
                    [
                        color_a,
                        pad_a,
                        color_b,
                        scale_m,
                        band_axis,
                        band_offset_m,
                        amount,
                        roughness,
                        metalness,
                        specular,
                        kind,
                        kind_param,
                        pad_c
                    ]
                ),
            ),
            ("Light", rust_struct!(GpuLight, [dir, irr])),
            (
                "SceneInfo",
                rust_struct!(GpuSceneInfo, [table, ambient, background, counts, lights]),
            ),
            ("Camera", rust_struct!(GpuCamera, [origin, c0, c1, c2, k, dims])),
            (
                "AreaLight",
                rust_struct!(GpuAreaLight, [center, half_u, half_v, normal_area, radiance]),
            ),
            (
                "PathInfo",
                rust_struct!(
                    GpuPathInfo,
                    [config, env_dims, env_offsets, zenith, horizon, ground, area]
                ),
            ),
            (
                "Params",
                rust_struct!(
                    GpuParams,
                    [
                        x_min,
                        y_max,
                        cell_m,
                        z_top,
                        rows,
                        cols,
                        spp,
                        first_sample,
                        sample_seed,
                        views,
                        end_sample,
                        pad_b
                    ]
                ),
            ),
            (
                "Node",
                rust_struct!(crate::render::bvh::FlatNode, [min, count, max, index]),
            ),
        ];
        for (name, rust) in cases {
            assert_eq!(
                wgsl_struct(&module, name),
                rust,
                "struct {name}: (fields, offsets), size"
            );
        }
        // TriNormals shares GpuTri's layout.
        assert_eq!(
            wgsl_struct(&module, "TriNormals").1,
            std::mem::size_of::<GpuTri>() as u32
        );
    }

    /// The prelude's constants are the CPU tracer's.
    #[test]
    fn prelude_states_the_cpu_constants() {
        let p = shader_prelude();
        assert!(p.contains(&format!("const HIT_TABLE: u32 = {}u;", u32::MAX - 1)), "{p}");
        assert!(p.contains("const NO_LABEL: u32 = 255u;"), "{p}");
        assert!(p.contains("const SHADOW_EPSILON_M: f32 = 0.0001;"), "{p}");
        assert!(p.contains("const TEXTURE_BAND: u32 = 5u;"), "{p}");
        assert!(p.contains(&format!("const PATH_SALT: u32 = {PATH_SALT}u;")), "{p}");
        for file in SHADER_FILES {
            assert!(
                !file.contains("const NO_LABEL") && !file.contains("const PATH_SALT"),
                "the shaders must not redefine the prelude's constants"
            );
        }
    }
}
