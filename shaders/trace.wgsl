// viewmap GPU ray tracer (shaders/path.wgsl, the path integrator, follows
// this file in one module): the same BVH, intersection, shading, textures and
// per-pixel sample hash as the CPU tracer (src/render/{bvh,cpu,shade,texture}.rs),
// for perspective views (view_main) and orthographic height maps (ortho_main).
// Keep the two in step: tests/gpu.rs compares them pixel by pixel.
// HIT_TABLE, HIT_NONE, SHADOW_EPSILON_M, NO_LABEL, MAX_LIGHTS and the
// TEXTURE_* kinds come from a prelude generated from Rust
// (src/render/gpu/layout.rs), and the structs' layouts are checked against
// the #[repr(C)] twins there.

struct Node {
    min: vec3<f32>,
    count: u32,
    max: vec3<f32>,
    index: u32,
};

// v0, e1 = v1 - v0, e2 = v2 - v0 (w unused).
struct Tri {
    v0: vec4<f32>,
    e1: vec4<f32>,
    e2: vec4<f32>,
};

struct TriNormals {
    n0: vec4<f32>,
    n1: vec4<f32>,
    n2: vec4<f32>,
};

// world_to_local as three affine rows; ids.x class id, ids.y instance id.
struct Object {
    r0: vec4<f32>,
    r1: vec4<f32>,
    r2: vec4<f32>,
    ids: vec4<u32>,
};

// A procedural texture (GpuMaterial in src/render/gpu/layout.rs).
struct Material {
    color_a: vec3<f32>,
    pad_a: f32,
    color_b: vec3<f32>,
    // noise scale, checker square, ring spacing or fleck cell (m)
    scale_m: f32,
    band_axis: vec3<f32>,
    band_offset_m: f32,
    // wood distortion, speckle density or band half width
    amount: f32,
    // the finish (assets::Finish): only the path integrator reads it
    roughness: f32,
    metalness: f32,
    specular: f32,
    // a TEXTURE_* kind, and noise octaves or wood seed
    kind: u32,
    kind_param: u32,
    pad_c: array<u32, 2>,
};

struct Light {
    dir: vec4<f32>,
    irr: vec4<f32>,
};

struct SceneInfo {
    // table centre x, y, half size, node count (as f32 is avoided: see counts)
    table: vec4<f32>,
    ambient: vec4<f32>,
    background: vec4<f32>,
    // lights, nodes, triangles, unused
    counts: vec4<u32>,
    lights: array<Light, MAX_LIGHTS>,
};

// Columns of T_world_camera's rotation, the origin, intrinsics, and
// (width, height, spp, view index).
struct Camera {
    origin: vec4<f32>,
    c0: vec4<f32>,
    c1: vec4<f32>,
    c2: vec4<f32>,
    k: vec4<f32>,
    dims: vec4<u32>,
};

struct Params {
    // the orthographic grid: x of column 0, y of row 0, spacing, ray start height
    x_min: f32,
    y_max: f32,
    cell_m: f32,
    z_top: f32,
    rows: u32,
    cols: u32,
    spp: u32,
    // the path integrator's samples in this dispatch: [first, end)
    first_sample: u32,
    // the per-pixel sample hash's seed, views in the batch
    sample_seed: u32,
    views: u32,
    end_sample: u32,
    pad_b: u32,
};

@group(0) @binding(0) var<storage, read> nodes: array<Node>;
@group(0) @binding(1) var<storage, read> tris: array<Tri>;
@group(0) @binding(2) var<storage, read> normals: array<TriNormals>;
@group(0) @binding(3) var<storage, read> tri_info: array<u32>;
@group(0) @binding(4) var<storage, read> objects: array<Object>;
@group(0) @binding(5) var<storage, read> materials: array<Material>;
@group(0) @binding(6) var<uniform> scene: SceneInfo;
@group(0) @binding(7) var<storage, read> cameras: array<Camera>;
@group(0) @binding(8) var<uniform> params: Params;
// Per pixel: packed sRGB, depth / height bits, label | instance << 8, hit triangle.
@group(0) @binding(9) var<storage, read_write> out_pixels: array<vec4<u32>>;

const INF: f32 = 3.0e38;
const F32_EPS: f32 = 1.1920929e-7;
const NAN_BITS: u32 = 0x7fc00000u;

// ---- randomness (src/random.rs) ----

fn pcg_hash(input: u32) -> u32 {
    let state = input * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

fn sample_hash(seed: u32, view: u32, pixel: u32, s: u32) -> u32 {
    var h = pcg_hash(seed ^ 0x6A09E667u);
    h = pcg_hash(h ^ view);
    h = pcg_hash(h ^ pixel);
    return pcg_hash(h ^ s);
}

fn unit_f32(h: u32) -> f32 {
    return f32(h >> 8u) * (1.0 / 16777216.0);
}

fn jitter(seed: u32, view: u32, pixel: u32, s: u32) -> vec2<f32> {
    return vec2<f32>(
        unit_f32(sample_hash(seed, view, pixel, 2u * s)) - 0.5,
        unit_f32(sample_hash(seed, view, pixel, 2u * s + 1u)) - 0.5,
    );
}

// ---- BVH traversal (src/render/bvh.rs) ----

fn inverse_dir(d: vec3<f32>) -> vec3<f32> {
    let s = select(vec3<f32>(-1.0), vec3<f32>(1.0), d >= vec3<f32>(0.0));
    return select(1.0 / d, s / F32_EPS, abs(d) <= vec3<f32>(F32_EPS));
}

// The ray's interval [near, far] in a box (src/render/bvh.rs box_interval).
fn box_interval(n: Node, o: vec3<f32>, inv: vec3<f32>) -> vec2<f32> {
    let t1 = (n.min - o) * inv;
    let t2 = (n.max - o) * inv;
    let lo = min(t1, t2);
    let hi = max(t1, t2);
    return vec2<f32>(max(max(max(lo.x, lo.y), lo.z), 0.0), min(min(hi.x, hi.y), hi.z));
}

fn slab(n: Node, o: vec3<f32>, inv: vec3<f32>, t_max: f32) -> f32 {
    let t1 = (n.min - o) * inv;
    let t2 = (n.max - o) * inv;
    let lo = min(t1, t2);
    let hi = max(t1, t2);
    let near = max(max(max(lo.x, lo.y), lo.z), 0.0);
    let far = min(min(min(hi.x, hi.y), hi.z), t_max);
    if near <= far {
        return near;
    }
    return INF;
}

fn intersect_tri(i: u32, o: vec3<f32>, d: vec3<f32>, t_max: f32) -> f32 {
    let tri = tris[i];
    let e1 = tri.e1.xyz;
    let e2 = tri.e2.xyz;
    let p = cross(d, e2);
    let det = dot(e1, p);
    if det == 0.0 {
        return INF;
    }
    let inv_det = 1.0 / det;
    let s = o - tri.v0.xyz;
    let u = dot(s, p) * inv_det;
    if u < 0.0 || u > 1.0 {
        return INF;
    }
    let q = cross(s, e1);
    let v = dot(d, q) * inv_det;
    if v < 0.0 || u + v > 1.0 {
        return INF;
    }
    let t = dot(e2, q) * inv_det;
    // t_max inclusive: ties reach the closest-hit rule below.
    if t > 0.0 && t <= t_max {
        return t;
    }
    return INF;
}

struct Hit {
    t: f32,
    tri: u32,
};

fn bvh_closest(o: vec3<f32>, d: vec3<f32>, t_max_in: f32) -> Hit {
    var best = Hit(t_max_in, HIT_NONE);
    if scene.counts.y == 0u {
        return best;
    }
    let inv = inverse_dir(d);
    if slab(nodes[0], o, inv, best.t) >= INF {
        return best;
    }
    var stack: array<u32, 64>;
    var sp = 0u;
    var node = nodes[0];
    loop {
        var descend = false;
        if node.count > 0u {
            let interval = box_interval(node, o, inv);
            for (var i = node.index; i < node.index + node.count; i++) {
                let t = intersect_tri(i, o, d, best.t);
                // The canonical rule: a hit counts only inside its leaf's
                // box interval; smallest t, then smallest triangle index.
                // A miss is INF, which must not tie with an unbounded limit.
                let inside = interval.x <= t && t <= interval.y;
                if inside && (t < best.t || (t == best.t && i < best.tri && t < INF)) {
                    best = Hit(t, i);
                }
            }
        } else {
            let ia = node.index;
            let ib = node.index + 1u;
            let ta = slab(nodes[ia], o, inv, best.t);
            let tb = slab(nodes[ib], o, inv, best.t);
            var near = ia;
            var far = ib;
            var t_near = ta;
            var t_far = tb;
            if tb < ta {
                near = ib;
                far = ia;
                t_near = tb;
                t_far = ta;
            }
            if t_near < INF {
                if t_far < INF {
                    stack[sp] = far;
                    sp += 1u;
                }
                node = nodes[near];
                descend = true;
            }
        }
        if !descend {
            // Pop, skipping boxes now beyond the closest hit.
            var found = false;
            loop {
                if sp == 0u {
                    break;
                }
                sp -= 1u;
                let candidate = nodes[stack[sp]];
                if slab(candidate, o, inv, best.t) < INF {
                    node = candidate;
                    found = true;
                    break;
                }
            }
            if !found {
                break;
            }
        }
    }
    return best;
}

fn bvh_any(o: vec3<f32>, d: vec3<f32>) -> bool {
    return bvh_any_before(o, d, INF);
}

// Whether o + t d (0 < t < t_max) meets an object triangle.
fn bvh_any_before(o: vec3<f32>, d: vec3<f32>, t_max: f32) -> bool {
    if scene.counts.y == 0u {
        return false;
    }
    let inv = inverse_dir(d);
    if slab(nodes[0], o, inv, t_max) >= INF {
        return false;
    }
    var stack: array<u32, 64>;
    var sp = 0u;
    var node = nodes[0];
    loop {
        var next = false;
        if node.count > 0u {
            for (var i = node.index; i < node.index + node.count; i++) {
                if intersect_tri(i, o, d, t_max) < t_max {
                    return true;
                }
            }
        } else {
            let ia = node.index;
            let ib = node.index + 1u;
            let ha = slab(nodes[ia], o, inv, t_max) < INF;
            let hb = slab(nodes[ib], o, inv, t_max) < INF;
            if ha && hb {
                stack[sp] = ib;
                sp += 1u;
                node = nodes[ia];
                next = true;
            } else if ha {
                node = nodes[ia];
                next = true;
            } else if hb {
                node = nodes[ib];
                next = true;
            }
        }
        if !next {
            if sp == 0u {
                return false;
            }
            sp -= 1u;
            node = nodes[stack[sp]];
        }
    }
    return false;
}

fn on_table(x: f32, y: f32) -> bool {
    return abs(x - scene.table.x) <= scene.table.z && abs(y - scene.table.y) <= scene.table.z;
}

fn closest(o: vec3<f32>, d: vec3<f32>) -> Hit {
    var best = Hit(INF, HIT_NONE);
    var t_limit = INF;
    if d.z < 0.0 && o.z > 0.0 {
        let t = -o.z / d.z;
        let p = o + d * t;
        if t < t_limit && on_table(p.x, p.y) {
            best = Hit(t, HIT_TABLE);
            t_limit = t;
        }
    }
    let h = bvh_closest(o, d, t_limit);
    if h.tri != HIT_NONE {
        best = h;
    }
    return best;
}

// ---- textures (src/render/texture.rs) ----

fn lattice(ix: i32, iy: i32, iz: i32, seed: u32) -> f32 {
    let key = (u32(ix) * 73856093u) ^ (u32(iy) * 19349663u) ^ (u32(iz) * 83492791u);
    let h = pcg_hash(key ^ (seed * 2654435761u));
    return f32(h >> 8u) * (1.0 / 16777216.0);
}

fn smooth_step01(t: f32) -> f32 {
    return t * t * (3.0 - 2.0 * t);
}

fn value_noise(p: vec3<f32>, seed: u32) -> f32 {
    let f = floor(p);
    let ix = i32(f.x);
    let iy = i32(f.y);
    let iz = i32(f.z);
    let t = p - f;
    let u = smooth_step01(t.x);
    let v = smooth_step01(t.y);
    let w = smooth_step01(t.z);
    let x00 = mix(lattice(ix, iy, iz, seed), lattice(ix + 1, iy, iz, seed), u);
    let x10 = mix(lattice(ix, iy + 1, iz, seed), lattice(ix + 1, iy + 1, iz, seed), u);
    let x01 = mix(lattice(ix, iy, iz + 1, seed), lattice(ix + 1, iy, iz + 1, seed), u);
    let x11 = mix(lattice(ix, iy + 1, iz + 1, seed), lattice(ix + 1, iy + 1, iz + 1, seed), u);
    return mix(mix(x00, x10, v), mix(x01, x11, v), w);
}

fn fbm(p: vec3<f32>, octaves: u32, seed: u32) -> f32 {
    var sum = 0.0;
    var norm = 0.0;
    var amp = 1.0;
    var q = p;
    let n = clamp(octaves, 1u, 8u);
    for (var o = 0u; o < n; o++) {
        sum += amp * value_noise(q, seed + o);
        norm += amp;
        amp *= 0.5;
        q *= 2.0;
    }
    return sum / norm;
}

fn albedo(m: Material, p: vec3<f32>) -> vec3<f32> {
    let kind = m.kind;
    if kind == TEXTURE_PLAIN {
        return m.color_a;
    }
    if kind == TEXTURE_NOISE {
        return mix(m.color_a, m.color_b, fbm(p / m.scale_m, m.kind_param, 17u));
    }
    if kind == TEXTURE_CHECKER {
        let q = floor(p / m.scale_m);
        let odd = (i32(q.x) + i32(q.y)) & 1;
        return select(m.color_b, m.color_a, odd == 0);
    }
    if kind == TEXTURE_WOOD {
        let s = m.scale_m;
        let seed = m.kind_param;
        let warp = fbm(vec3<f32>(p.x / (40.0 * s), p.y / (6.0 * s), 0.0), 3u, seed);
        let f = p.y / s + m.amount * 6.0 * warp;
        let ring = 0.5 + 0.5 * sin(6.2831855 * f);
        let fine = value_noise(vec3<f32>(p.x / (4.0 * s), p.y / (0.3 * s), 0.0), seed + 7u);
        return mix(m.color_a, m.color_b, min(ring * ring * ring * 0.8 + 0.2 * fine, 1.0));
    }
    if kind == TEXTURE_SPECKLE {
        let q = floor(p / m.scale_m);
        let h = lattice(i32(q.x), i32(q.y), i32(q.z), 101u);
        return select(m.color_a, m.color_b, h < m.amount);
    }
    // TEXTURE_BAND
    let dist = dot(p, m.band_axis) - m.band_offset_m;
    return select(m.color_a, m.color_b, abs(dist) < m.amount);
}

// ---- shading (src/render/shade.rs) ----

struct Surface {
    ok: bool,
    position: vec3<f32>,
    geometric: vec3<f32>,
    shading: vec3<f32>,
    material: u32,
    object: u32,
    class_id: u32,
    instance_id: u32,
};

fn surface(o: vec3<f32>, d: vec3<f32>, hit: Hit) -> Surface {
    var s: Surface;
    s.ok = false;
    if hit.tri == HIT_NONE {
        return s;
    }
    let position = o + d * hit.t;
    s.ok = true;
    if hit.tri == HIT_TABLE {
        s.position = vec3<f32>(position.x, position.y, 0.0);
        s.geometric = vec3<f32>(0.0, 0.0, 1.0);
        s.shading = vec3<f32>(0.0, 0.0, 1.0);
        s.material = 0u;
        s.object = HIT_NONE;
        s.class_id = 0u;
        s.instance_id = 0u;
        return s;
    }
    let tri = tris[hit.tri];
    let e1 = tri.e1.xyz;
    let e2 = tri.e2.xyz;
    // Barycentrics (Moller-Trumbore, unscaled) as in cpu::barycentric.
    let p = cross(d, e2);
    let inv_det = 1.0 / dot(e1, p);
    let sv = o - tri.v0.xyz;
    let u = dot(sv, p) * inv_det;
    let q = cross(sv, e1);
    let v = dot(d, q) * inv_det;
    let w0 = 1.0 - u - v;
    let n = normals[hit.tri];
    var geometric = cross(e1, e2);
    let gl = length(geometric);
    if gl > 0.0 {
        geometric = geometric / gl;
    }
    var shading = n.n0.xyz * w0 + n.n1.xyz * u + n.n2.xyz * v;
    let sl = length(shading);
    if sl > 0.0 {
        shading = shading / sl;
    } else {
        shading = geometric;
    }
    if dot(geometric, d) > 0.0 {
        geometric = -geometric;
    }
    if dot(shading, geometric) < 0.0 {
        shading = -shading;
    }
    let info = tri_info[hit.tri];
    let object = info & 0xffffu;
    s.position = position;
    s.geometric = geometric;
    s.shading = shading;
    s.material = info >> 16u;
    s.object = object;
    s.class_id = objects[object].ids.x;
    s.instance_id = objects[object].ids.y;
    return s;
}

fn texture_point(s: Surface) -> vec3<f32> {
    if s.object == HIT_NONE {
        return s.position;
    }
    let ob = objects[s.object];
    let p = vec4<f32>(s.position, 1.0);
    return vec3<f32>(dot(ob.r0, p), dot(ob.r1, p), dot(ob.r2, p));
}

fn shade(s: Surface) -> vec3<f32> {
    let a = albedo(materials[s.material], texture_point(s));
    var irradiance = scene.ambient.xyz;
    let origin = s.position + s.geometric * SHADOW_EPSILON_M;
    for (var i = 0u; i < scene.counts.x; i++) {
        let l = scene.lights[i].dir.xyz;
        let cos_s = dot(s.shading, l);
        if cos_s <= 0.0 || dot(s.geometric, l) <= 0.0 {
            continue;
        }
        if !bvh_any(origin, l) {
            irradiance += scene.lights[i].irr.xyz * cos_s;
        }
    }
    return a * irradiance;
}

fn radiance(o: vec3<f32>, d: vec3<f32>) -> vec3<f32> {
    let s = surface(o, d, closest(o, d));
    if s.ok {
        return shade(s);
    }
    return scene.background.xyz;
}

fn linear_to_srgb8(v: f32) -> u32 {
    let c = clamp(v, 0.0, 1.0);
    var s: f32;
    if c <= 0.0031308 {
        s = 12.92 * c;
    } else {
        s = 1.055 * pow(c, 1.0 / 2.4) - 0.055;
    }
    return u32(s * 255.0 + 0.5);
}

fn pack_rgb(c: vec3<f32>) -> u32 {
    return linear_to_srgb8(c.x) | (linear_to_srgb8(c.y) << 8u) | (linear_to_srgb8(c.z) << 16u);
}

// ---- entry points ----

fn camera_dir(cam: Camera, u: f32, v: f32) -> vec3<f32> {
    let x = (u - cam.k.z) / cam.k.x;
    let y = (v - cam.k.w) / cam.k.y;
    return cam.c0.xyz * x + cam.c1.xyz * y + cam.c2.xyz;
}

@compute @workgroup_size(8, 8, 1)
fn view_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.z >= params.views {
        return;
    }
    let cam = cameras[gid.z];
    let w = cam.dims.x;
    let h = cam.dims.y;
    if gid.x >= w || gid.y >= h {
        return;
    }
    let col = gid.x;
    let row = gid.y;
    let pixel = row * w + col;
    let seed = params.sample_seed;
    let view = cam.dims.w;
    let spp = max(cam.dims.z, 1u);
    let o = cam.origin.xyz;
    let d = camera_dir(cam, f32(col), f32(row));
    let hit = closest(o, d);
    let s = surface(o, d, hit);
    var color: vec3<f32>;
    var depth_bits = NAN_BITS;
    var label = NO_LABEL;
    var instance = 0u;
    if s.ok {
        color = shade(s);
        depth_bits = bitcast<u32>(hit.t);
        label = s.class_id;
        instance = s.instance_id;
    } else {
        color = scene.background.xyz;
    }
    for (var k = 1u; k < spp; k++) {
        let j = jitter(seed, view, pixel, k);
        color += radiance(o, camera_dir(cam, f32(col) + j.x, f32(row) + j.y));
    }
    let out_index = gid.z * w * h + pixel;
    out_pixels[out_index] = vec4<u32>(pack_rgb(color / f32(spp)), depth_bits, label | (instance << 8u), hit.tri);
}

@compute @workgroup_size(8, 8, 1)
fn ortho_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let rows = params.rows;
    let cols = params.cols;
    if gid.x >= cols || gid.y >= rows {
        return;
    }
    let col = gid.x;
    let row = gid.y;
    let pixel = row * cols + col;
    let x_min = params.x_min;
    let y_max = params.y_max;
    let cell = params.cell_m;
    let z_top = params.z_top;
    let spp = max(params.spp, 1u);
    let seed = params.sample_seed;
    let d = vec3<f32>(0.0, 0.0, -1.0);
    let o = vec3<f32>(x_min + f32(col) * cell, y_max - f32(row) * cell, z_top);
    let hit = closest(o, d);
    let s = surface(o, d, hit);
    var color: vec3<f32>;
    var height_bits = NAN_BITS;
    var label = NO_LABEL;
    var instance = 0u;
    if s.ok {
        color = shade(s);
        if hit.tri == HIT_TABLE {
            height_bits = bitcast<u32>(0.0);
        } else {
            height_bits = bitcast<u32>(max(s.position.z, 0.0));
        }
        label = s.class_id;
        instance = s.instance_id;
    } else {
        color = scene.background.xyz;
    }
    for (var k = 1u; k < spp; k++) {
        let j = jitter(seed, 0xffffffffu, pixel, k);
        let oj = vec3<f32>(x_min + (f32(col) + j.y) * cell, y_max - (f32(row) + j.x) * cell, z_top);
        color += radiance(oj, d);
    }
    out_pixels[pixel] = vec4<u32>(pack_rgb(color / f32(spp)), height_bits, label | (instance << 8u), hit.tri);
}
