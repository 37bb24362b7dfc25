// viewmap GPU path integrator: appended to trace.wgsl (whose traversal,
// surfaces and textures it uses), the WGSL twin of
// src/render/{integrator,bsdf,light}.rs. Each pixel sample draws the same
// counter-based stream as the CPU (seed ^ PATH_SALT, view, pixel,
// sample * DIMS_PER_SAMPLE + dimension) in the same order, so both
// integrators estimate the same expectation; tests/gpu.rs compares the
// per-pixel means statistically. The film runs on the CPU after readback.
// PATH_SALT, DIMS_PER_SAMPLE, ROULETTE_AFTER, MAX_AREA_LIGHTS and the
// ENV_* kinds come from the generated prelude.

// A rectangle emitting on the side of `normal_area.xyz`; w: its area (m^2).
struct AreaLight {
    center: vec4<f32>,
    half_u: vec4<f32>,
    half_v: vec4<f32>,
    normal_area: vec4<f32>,
    radiance: vec4<f32>,
};

struct PathInfo {
    // area lights, an ENV_* kind, max bounces, 1 if the environment is black
    config: vec4<u32>,
    // the sampling grid's rows and columns, the image's width and height
    env_dims: vec4<u32>,
    // offsets into env_table: marginal cdf, conditional cdfs, texels (rgb)
    env_offsets: vec4<u32>,
    // uniform radiance or zenith (w: the image's rotation about +z, rad)
    zenith: vec4<f32>,
    horizon: vec4<f32>,
    ground: vec4<f32>,
    area: array<AreaLight, MAX_AREA_LIGHTS>,
};

@group(1) @binding(0) var<uniform> path: PathInfo;
// The environment's sampling tables and image texels.
@group(1) @binding(1) var<storage, read> env_table: array<f32>;

const PI: f32 = 3.14159265;
const FRAC_1_PI: f32 = 0.31830988;
const MIN_ALPHA: f32 = 1e-3;
const F32_MAX: f32 = 3.4028235e38;

// ---- sample streams (integrator.rs SampleStream) ----

struct Stream {
    seed: u32,
    view: u32,
    pixel: u32,
    next: u32,
};

fn stream_new(seed: u32, view: u32, pixel: u32, s: u32) -> Stream {
    return Stream(seed ^ PATH_SALT, view, pixel, s * DIMS_PER_SAMPLE);
}

fn next_unit(st: ptr<function, Stream>) -> f32 {
    let u = unit_f32(sample_hash((*st).seed, (*st).view, (*st).pixel, (*st).next));
    (*st).next = (*st).next + 1u;
    return u;
}

fn luminance(c: vec3<f32>) -> f32 {
    return 0.2126 * c.x + 0.7152 * c.y + 0.0722 * c.z;
}

fn is_finite3(v: vec3<f32>) -> bool {
    return all(abs(v) <= vec3<f32>(F32_MAX));
}

fn normalize_or_zero(v: vec3<f32>) -> vec3<f32> {
    let len = length(v);
    if len > 0.0 && len <= F32_MAX {
        return v / len;
    }
    return vec3<f32>(0.0);
}

// ---- the BSDF (bsdf.rs) ----

struct Bsdf {
    t: vec3<f32>,
    b: vec3<f32>,
    n: vec3<f32>,
    geometric: vec3<f32>,
    // wo in the local frame, its z at least 1e-4
    wo: vec3<f32>,
    alpha: f32,
    specular: vec3<f32>,
    diffuse: vec3<f32>,
    p_specular: f32,
};

fn to_local(f: Bsdf, v: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(dot(v, f.t), dot(v, f.b), dot(v, f.n));
}

fn to_world(f: Bsdf, v: vec3<f32>) -> vec3<f32> {
    return f.t * v.x + f.b * v.y + f.n * v.z;
}

fn schlick(f0: vec3<f32>, cos_t: f32) -> vec3<f32> {
    let m = clamp(1.0 - cos_t, 0.0, 1.0);
    let m2 = m * m;
    return f0 + (vec3<f32>(1.0) - f0) * (m2 * m2 * m);
}

fn ggx_d(h: vec3<f32>, alpha: f32) -> f32 {
    let a2 = alpha * alpha;
    let c2 = h.z * h.z;
    let d = c2 * (a2 - 1.0) + 1.0;
    return a2 / (PI * d * d);
}

fn ggx_lambda(w: vec3<f32>, alpha: f32) -> f32 {
    let c2 = w.z * w.z;
    let s2 = max(1.0 - c2, 0.0);
    if c2 <= 0.0 {
        return F32_MAX;
    }
    let t2 = s2 / c2;
    return 0.5 * (-1.0 + sqrt(1.0 + alpha * alpha * t2));
}

fn bsdf_new(n_in: vec3<f32>, g: vec3<f32>, wo: vec3<f32>, albedo: vec3<f32>, m: Material) -> Bsdf {
    var f: Bsdf;
    // An interpolated normal can face away from the viewer; shade with the
    // geometric one there.
    var n = g;
    if dot(n_in, wo) > 1e-4 {
        n = n_in;
    }
    // Duff et al. 2017 (bsdf.rs Frame::new).
    let sg = select(1.0, -1.0, (bitcast<u32>(n.z) & 0x80000000u) != 0u);
    let a = -1.0 / (sg + n.z);
    let bb = n.x * n.y * a;
    f.t = vec3<f32>(1.0 + sg * n.x * n.x * a, sg * bb, -sg * n.x);
    f.b = vec3<f32>(bb, sg + n.y * n.y * a, -n.y);
    f.n = n;
    f.geometric = g;
    let wo_local = to_local(f, wo);
    let cos_o = max(wo_local.z, 1e-4);
    let f0 = mix(vec3<f32>(m.specular), albedo, m.metalness);
    var specular = vec3<f32>(0.0);
    if m.specular > 0.0 || m.metalness > 0.0 {
        specular = schlick(f0, cos_o);
    }
    let diffuse = (vec3<f32>(1.0) - specular) * (1.0 - m.metalness) * albedo * FRAC_1_PI;
    let ls = luminance(specular);
    let ld = luminance(diffuse * PI);
    var ps = 0.0;
    if ls <= 0.0 {
        ps = 0.0;
    } else if ld <= 0.0 {
        ps = 1.0;
    } else {
        ps = clamp(ls / (ls + ld), 0.1, 0.9);
    }
    f.wo = vec3<f32>(wo_local.x, wo_local.y, cos_o);
    f.alpha = max(m.roughness * m.roughness, MIN_ALPHA);
    f.specular = specular;
    f.diffuse = diffuse;
    f.p_specular = ps;
    return f;
}

// The specular lobe's f (x) and its own pdf (w) at a local l.
fn specular_eval(f: Bsdf, l: vec3<f32>) -> vec4<f32> {
    let o = f.wo;
    let h = normalize_or_zero(o + l);
    if h.z <= 0.0 {
        return vec4<f32>(0.0);
    }
    let d = ggx_d(h, f.alpha);
    let lo = ggx_lambda(o, f.alpha);
    let g2 = 1.0 / (1.0 + lo + ggx_lambda(l, f.alpha));
    let g1 = 1.0 / (1.0 + lo);
    return vec4<f32>(f.specular * (d * g2 / (4.0 * o.z * l.z)), g1 * d / (4.0 * o.z));
}

// f(wo, wi) without the cosine (xyz) and the sampling pdf of wi (w).
fn bsdf_eval(f: Bsdf, wi: vec3<f32>) -> vec4<f32> {
    if dot(wi, f.geometric) <= 0.0 {
        return vec4<f32>(0.0);
    }
    let l = to_local(f, wi);
    if l.z <= 0.0 {
        return vec4<f32>(0.0);
    }
    var value = f.diffuse;
    var pdf = (1.0 - f.p_specular) * l.z * FRAC_1_PI;
    if f.p_specular > 0.0 {
        let s = specular_eval(f, l);
        value += s.xyz;
        pdf += f.p_specular * s.w;
    }
    return vec4<f32>(value, pdf);
}

fn cosine_hemisphere(u1: f32, u2: f32) -> vec3<f32> {
    let r = sqrt(u1);
    let phi = 2.0 * PI * u2;
    return vec3<f32>(r * cos(phi), r * sin(phi), sqrt(max(1.0 - u1, 0.0)));
}

// Heitz 2018, "Sampling the GGX Distribution of Visible Normals".
fn sample_ggx_vndf(wo: vec3<f32>, alpha: f32, u1: f32, u2: f32) -> vec3<f32> {
    let vh = normalize(vec3<f32>(alpha * wo.x, alpha * wo.y, wo.z));
    let len2 = vh.x * vh.x + vh.y * vh.y;
    var t1 = vec3<f32>(1.0, 0.0, 0.0);
    if len2 > 0.0 {
        t1 = vec3<f32>(-vh.y, vh.x, 0.0) / sqrt(len2);
    }
    let t2 = cross(vh, t1);
    let r = sqrt(u1);
    let phi = 2.0 * PI * u2;
    let p1 = r * cos(phi);
    let s = 0.5 * (1.0 + vh.z);
    let p2 = (1.0 - s) * sqrt(max(1.0 - p1 * p1, 0.0)) + s * r * sin(phi);
    let nh = t1 * p1 + t2 * p2 + vh * sqrt(max(1.0 - p1 * p1 - p2 * p2, 0.0));
    return normalize(vec3<f32>(alpha * nh.x, alpha * nh.y, max(nh.z, 0.0)));
}

struct BsdfSample {
    ok: bool,
    wi: vec3<f32>,
    f: vec3<f32>,
    pdf: f32,
};

fn bsdf_sample(f: Bsdf, u0: f32, u1: f32, u2: f32) -> BsdfSample {
    var out: BsdfSample;
    out.ok = false;
    var l: vec3<f32>;
    if u0 < f.p_specular {
        let h = sample_ggx_vndf(f.wo, f.alpha, u1, u2);
        l = 2.0 * dot(f.wo, h) * h - f.wo;
        if l.z <= 0.0 {
            return out;
        }
    } else {
        l = cosine_hemisphere(u1, u2);
    }
    out.wi = to_world(f, l);
    let e = bsdf_eval(f, out.wi);
    out.f = e.xyz;
    out.pdf = e.w;
    out.ok = e.w > 0.0;
    return out;
}

// ---- lights (light.rs) ----

// Where o + t d (0 < t < t_max) meets area light i, or F32_MAX.
fn rect_intersect(i: u32, o: vec3<f32>, d: vec3<f32>, t_max: f32) -> f32 {
    let light = path.area[i];
    let n = light.normal_area.xyz;
    let denom = dot(d, n);
    if denom == 0.0 {
        return F32_MAX;
    }
    let t = dot(light.center.xyz - o, n) / denom;
    if !(t > 0.0 && t < t_max) {
        return F32_MAX;
    }
    let p = o + d * t - light.center.xyz;
    let hu = light.half_u.xyz;
    let hv = light.half_v.xyz;
    let su = dot(p, hu) / dot(hu, hu);
    let sv = dot(p, hv) / dot(hv, hv);
    if abs(su) <= 1.0 && abs(sv) <= 1.0 {
        return t;
    }
    return F32_MAX;
}

struct LightSample {
    ok: bool,
    wi: vec3<f32>,
    // F32_MAX for the environment
    distance: f32,
    pdf: f32,
    radiance: vec3<f32>,
};

fn rect_sample(i: u32, p: vec3<f32>, u1: f32, u2: f32) -> LightSample {
    var out: LightSample;
    out.ok = false;
    let light = path.area[i];
    let q = light.center.xyz + light.half_u.xyz * (2.0 * u1 - 1.0) + light.half_v.xyz * (2.0 * u2 - 1.0);
    let to_q = q - p;
    let d2 = dot(to_q, to_q);
    let distance = sqrt(d2);
    let wi = to_q / distance;
    let cos_l = -dot(wi, light.normal_area.xyz);
    if cos_l <= 0.0 || !(distance <= F32_MAX) || distance <= 0.0 {
        return out;
    }
    out.ok = true;
    out.wi = wi;
    out.distance = distance;
    out.pdf = d2 / (cos_l * light.normal_area.w);
    out.radiance = light.radiance.xyz;
    return out;
}

fn rotate_z(d: vec3<f32>, angle: f32) -> vec3<f32> {
    if angle == 0.0 {
        return d;
    }
    let s = sin(angle);
    let c = cos(angle);
    return vec3<f32>(c * d.x - s * d.y, s * d.x + c * d.y, d.z);
}

// Equirectangular (u, v) of a direction, in [0, 1)^2 (light.rs equirect_of).
fn equirect_of(d_in: vec3<f32>, rotation: f32) -> vec2<f32> {
    let d = rotate_z(d_in, -rotation);
    let phi = atan2(d.y, d.x);
    let u0 = 0.5 + phi / (2.0 * PI);
    let u = u0 - floor(u0);
    let v = acos(clamp(d.z, -1.0, 1.0)) / PI;
    return vec2<f32>(min(u, 1.0 - F32_EPS), min(v, 1.0 - F32_EPS));
}

fn env_radiance(d: vec3<f32>) -> vec3<f32> {
    let kind = path.config.y;
    if kind == ENV_UNIFORM {
        return path.zenith.xyz;
    }
    if kind == ENV_GRADIENT {
        if d.z >= 0.0 {
            return mix(path.horizon.xyz, path.zenith.xyz, sqrt(d.z));
        }
        return path.ground.xyz;
    }
    let width = path.env_dims.z;
    let height = path.env_dims.w;
    let uv = equirect_of(d, path.zenith.w);
    let c = min(u32(uv.x * f32(width)), width - 1u);
    let r = min(u32(uv.y * f32(height)), height - 1u);
    let at = path.env_offsets.z + 3u * (r * width + c);
    return vec3<f32>(env_table[at], env_table[at + 1u], env_table[at + 2u]);
}

// A piecewise-constant distribution of n cells whose cdf (n + 1 entries)
// starts at env_table[offset]: (continuous sample, cell, density).
fn distribution_sample(offset: u32, n: u32, u: f32) -> vec3<f32> {
    // Entries <= u (partition_point), by bisection.
    var lo = 0u;
    var hi = n + 1u;
    loop {
        if lo >= hi {
            break;
        }
        let mid = (lo + hi) / 2u;
        if env_table[offset + mid] <= u {
            lo = mid + 1u;
        } else {
            hi = mid;
        }
    }
    let cell = clamp(lo, 1u, n) - 1u;
    let c0 = env_table[offset + cell];
    let width = env_table[offset + cell + 1u] - c0;
    var within = 0.5;
    if width > 0.0 {
        within = (u - c0) / width;
    }
    let x = min((f32(cell) + clamp(within, 0.0, 1.0)) / f32(n), 1.0 - F32_EPS);
    return vec3<f32>(x, f32(cell), width * f32(n));
}

fn distribution_density(offset: u32, n: u32, cell: u32) -> f32 {
    return (env_table[offset + cell + 1u] - env_table[offset + cell]) * f32(n);
}

fn env_sample(u1: f32, u2: f32) -> LightSample {
    var out: LightSample;
    out.ok = false;
    let rows = path.env_dims.x;
    let cols = path.env_dims.y;
    let mv = distribution_sample(path.env_offsets.x, rows, u1);
    let row = u32(mv.y);
    let mu = distribution_sample(path.env_offsets.y + row * (cols + 1u), cols, u2);
    let sin_t = sin(mv.x * PI);
    let cos_t = cos(mv.x * PI);
    if sin_t <= 0.0 {
        return out;
    }
    let phi = (mu.x - 0.5) * 2.0 * PI + path.zenith.w;
    let wi = vec3<f32>(sin_t * cos(phi), sin_t * sin(phi), cos_t);
    out.ok = true;
    out.wi = wi;
    out.distance = F32_MAX;
    out.pdf = mu.z * mv.z / (2.0 * PI * PI * sin_t);
    out.radiance = env_radiance(wi);
    return out;
}

fn env_pdf(d: vec3<f32>) -> f32 {
    let rows = path.env_dims.x;
    let cols = path.env_dims.y;
    let uv = equirect_of(d, path.zenith.w);
    let row = min(u32(uv.y * f32(rows)), rows - 1u);
    let col = min(u32(uv.x * f32(cols)), cols - 1u);
    let sin_t = sin(uv.y * PI);
    if sin_t <= 0.0 {
        return 0.0;
    }
    let marginal = distribution_density(path.env_offsets.x, rows, row);
    let conditional = distribution_density(path.env_offsets.y + row * (cols + 1u), cols, col);
    return marginal * conditional / (2.0 * PI * PI * sin_t);
}

// ---- the integrator (integrator.rs path_radiance, MIS) ----

fn power_heuristic(a: f32, b: f32) -> f32 {
    let a2 = a * a;
    let b2 = b * b;
    if a2 + b2 > 0.0 {
        return a2 / (a2 + b2);
    }
    return 0.0;
}

// Whether the table, an area light other than `except`, or a triangle
// blocks o + t d before t_max.
fn blocked(o: vec3<f32>, d: vec3<f32>, t_max: f32, except: u32) -> bool {
    if d.z < 0.0 && o.z > 0.0 {
        let t = -o.z / d.z;
        let p = o + d * t;
        if t < t_max && on_table(p.x, p.y) {
            return true;
        }
    }
    for (var i = 0u; i < path.config.x; i++) {
        if i != except && rect_intersect(i, o, d, t_max) < F32_MAX {
            return true;
        }
    }
    return bvh_any_before(o, d, t_max);
}

fn path_radiance(origin: vec3<f32>, dir: vec3<f32>, st: ptr<function, Stream>) -> vec3<f32> {
    let n_dir = scene.counts.x;
    let n_area = path.config.x;
    let env_black = path.config.w != 0u;
    let n_lights = n_dir + n_area + select(1u, 0u, env_black);
    if n_lights == 0u {
        return vec3<f32>(0.0);
    }
    let max_bounces = path.config.z;
    let pick_pdf = 1.0 / f32(n_lights);
    var radiance = vec3<f32>(0.0);
    var beta = vec3<f32>(1.0);
    var o = origin;
    var d = normalize(dir);
    var bsdf_pdf = 0.0;
    var depth = 0u;
    loop {
        let hit = closest(o, d);
        // An area light in front of the hit, or the environment on a miss.
        var light_t = hit.t;
        var light_i = HIT_NONE;
        for (var i = 0u; i < n_area; i++) {
            let t = rect_intersect(i, o, d, light_t);
            if t < F32_MAX {
                light_t = t;
                light_i = i;
            }
        }
        var emitted = false;
        var le = vec3<f32>(0.0);
        var light_pdf = 0.0;
        if light_i != HIT_NONE {
            let light = path.area[light_i];
            let n = light.normal_area.xyz;
            if dot(d, n) < 0.0 {
                le = light.radiance.xyz;
            }
            let cos_l = -dot(d, n);
            var pdf = 0.0;
            if cos_l > 0.0 {
                pdf = light_t * light_t / (cos_l * light.normal_area.w);
            }
            light_pdf = pick_pdf * pdf;
            emitted = true;
        } else if hit.tri == HIT_NONE {
            var pdf = 0.0;
            if !env_black {
                pdf = env_pdf(d);
            }
            le = env_radiance(d);
            light_pdf = pick_pdf * pdf;
            emitted = true;
        }
        if emitted {
            var weight = 1.0;
            if bsdf_pdf != 0.0 {
                weight = power_heuristic(bsdf_pdf, light_pdf);
            }
            radiance += beta * le * weight;
            break;
        }
        let s = surface(o, d, hit);
        if !s.ok {
            break;
        }
        if depth == max_bounces {
            break;
        }
        depth += 1u;
        let material = materials[s.material];
        let albedo_rgb = albedo(material, texture_point(s));
        let bsdf = bsdf_new(s.shading, s.geometric, -d, albedo_rgb, material);
        let p = s.position + s.geometric * SHADOW_EPSILON_M;
        let n = bsdf.n;

        // Next-event estimation: one light, chosen uniformly.
        let pick = min(u32(next_unit(st) * f32(n_lights)), n_lights - 1u);
        let u1 = next_unit(st);
        let u2 = next_unit(st);
        if pick < n_dir {
            let wi = scene.lights[pick].dir.xyz;
            let e = bsdf_eval(bsdf, wi);
            if any(e.xyz != vec3<f32>(0.0)) && !blocked(p, wi, INF, HIT_NONE) {
                let irr = scene.lights[pick].irr.xyz * PI * max(dot(wi, n), 0.0);
                radiance += beta * e.xyz * irr / pick_pdf;
            }
        } else {
            let area = pick - n_dir;
            var ls: LightSample;
            var except = HIT_NONE;
            if area < n_area {
                ls = rect_sample(area, p, u1, u2);
                except = area;
            } else {
                ls = env_sample(u1, u2);
            }
            if ls.ok && ls.pdf > 0.0 {
                let e = bsdf_eval(bsdf, ls.wi);
                var t_max = INF;
                if ls.distance < F32_MAX {
                    t_max = ls.distance * (1.0 - 1e-4);
                }
                if any(e.xyz != vec3<f32>(0.0)) && !blocked(p, ls.wi, t_max, except) {
                    let lp = ls.pdf * pick_pdf;
                    let weight = power_heuristic(lp, e.w);
                    radiance += beta * e.xyz * ls.radiance * (max(dot(ls.wi, n), 0.0) * weight / lp);
                }
            }
        }

        // Continue along a BSDF sample.
        let b0 = next_unit(st);
        let b1 = next_unit(st);
        let b2 = next_unit(st);
        let bs = bsdf_sample(bsdf, b0, b1, b2);
        if !bs.ok {
            break;
        }
        beta *= bs.f * (max(dot(bs.wi, n), 0.0) / bs.pdf);
        bsdf_pdf = bs.pdf;
        o = p;
        d = bs.wi;
        let roulette = next_unit(st);
        if depth > ROULETTE_AFTER {
            let survive = min(max(max(beta.x, beta.y), beta.z), 0.95);
            if roulette >= survive {
                break;
            }
            beta /= survive;
        }
        if !is_finite3(beta) {
            break;
        }
    }
    return radiance;
}

// Adds samples [params.first_sample, params.end_sample) of a pixel to its
// running sums in out_pixels (rgb radiance bits, squared luminance in w),
// which the first dispatch of a pixel starts from zero. The host splits a
// pixel's samples over several dispatches because llvmpipe (lavapipe)
// stops every loop of an invocation after 65,535 iterations in all
// (LP_MAX_TGSI_LOOP_ITERATIONS), which a few dozen path samples through a
// BVH reach; the sums are the same as one loop's.
fn accumulate(index: u32, origin_of: u32, view: u32, pixel: u32, col: f32, row: f32, cam: Camera) {
    var sum = vec3<f32>(0.0);
    var sum_sq = 0.0;
    if params.first_sample > 0u {
        let previous = out_pixels[index];
        sum = bitcast<vec3<f32>>(previous.xyz);
        sum_sq = bitcast<f32>(previous.w);
    }
    let seed = params.sample_seed;
    for (var k = params.first_sample; k < params.end_sample; k++) {
        var j = vec2<f32>(0.0);
        if k > 0u {
            j = jitter(seed, view, pixel, k);
        }
        var o: vec3<f32>;
        var d: vec3<f32>;
        if origin_of == ORIGIN_CAMERA {
            o = cam.origin.xyz;
            d = camera_dir(cam, col + j.x, row + j.y);
        } else {
            o = vec3<f32>(params.x_min + (col + j.y) * params.cell_m, params.y_max - (row + j.x) * params.cell_m, params.z_top);
            d = vec3<f32>(0.0, 0.0, -1.0);
        }
        var st = stream_new(seed, view, pixel, k);
        let l = path_radiance(o, d, &st);
        sum += l;
        let y = luminance(l);
        sum_sq += y * y;
    }
    out_pixels[index] = vec4<u32>(bitcast<vec3<u32>>(sum), bitcast<u32>(sum_sq));
}

const ORIGIN_CAMERA: u32 = 0u;
const ORIGIN_GRID: u32 = 1u;

// Per pixel of each view: the sums of the path samples' linear radiance
// and squared luminance; sample 0 through the pixel centre.
@compute @workgroup_size(8, 8, 1)
fn path_view_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.z >= params.views {
        return;
    }
    let cam = cameras[gid.z];
    let w = cam.dims.x;
    let h = cam.dims.y;
    if gid.x >= w || gid.y >= h {
        return;
    }
    let pixel = gid.y * w + gid.x;
    accumulate(gid.z * w * h + pixel, ORIGIN_CAMERA, cam.dims.w, pixel, f32(gid.x), f32(gid.y), cam);
}

// The height map's path-traced RGB sums (rays straight down).
@compute @workgroup_size(8, 8, 1)
fn path_ortho_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let cols = params.cols;
    if gid.x >= cols || gid.y >= params.rows {
        return;
    }
    let pixel = gid.y * cols + gid.x;
    var unused: Camera;
    accumulate(pixel, ORIGIN_GRID, 0xffffffffu, pixel, f32(gid.x), f32(gid.y), unused);
}
