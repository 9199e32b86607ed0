// Ray casting with the illumination models of ch. 4 (render/illuminated.rs,
// shadow.rs, ao.rs, ambient.rs), appended to ea.wgsl: its ray, lattice,
// leaps and per-step classification, with the models' caches read from
// storage buffers in the CPU's trilinear order.
//
// The ambient model reads the ray's transmittance a radius r behind each
// sample (Algorithm 4.1, the attenuation from the sphere's exit toward the
// eye). The CPU keeps the transmittance's history per ray; a GPU thread
// cannot hold an unbounded list, so a second cursor walks the same segments
// r behind the first and classifies them again: the same numbers, in
// constant memory.

struct Illum {
    field_dims: vec4u,  // the model's cache: nx, ny, nz, channels
    field_lo: vec4f,    // its lattice's origin (world); w: ambient radius (world)
    field_inv: vec4f,   // 1 / its spacing; w: albedo
    occ_dims: vec4u,    // the fill light's occlusion (ambient with ao_fill > 0)
    occ_lo: vec4f,      // w: ao_fill
    occ_inv: vec4f,     // w: emission
    slice: vec4f,       // the phase slice: n_theta, n_tau, tau entries per unit, g
    counts: vec4u,      // lights, model (0 shadow, 1 ao, 2 ambient), fill light on
    light_pos: array<vec4f, 8>,    // point: position, w = 1; directional: unit travel, w = 0
    light_color: array<vec4f, 8>,
}

const SHADOW: u32 = 0u;
const AO: u32 = 1u;
const AMBIENT: u32 = 2u;
const FOUR_PI: f32 = 12.566370614359172;

@group(1) @binding(0) var<uniform> I: Illum;
@group(1) @binding(1) var<storage, read> field: array<f32>;
@group(1) @binding(2) var<storage, read> fill: array<f32>;
@group(1) @binding(3) var<storage, read> slice_values: array<f32>;

// Channel ch of the model's cache (which = 0) or the fill light's
// occlusion (1) at a cell.
fn lerp_field(c: Cell, ch: u32, which: u32) -> f32 {
    var v: array<f32, 8>;
    for (var k = 0u; k < 8u; k++) {
        let at = c.base + ch + corner(c, k);
        if (which == 0u) {
            v[k] = field[at];
        } else {
            v[k] = fill[at];
        }
    }
    return lerp8(v, c.a);
}

fn travel(l: u32, p: vec3f) -> vec3f {
    return travel_of(I.light_pos[l], p);
}

fn hg(cos: f32, g: f32) -> f32 {
    let d = 1.0 + g * g - 2.0 * g * cos;
    return (1.0 - g * g) / (FOUR_PI * d * sqrt(d));
}

// table::fast_acos (Abramowitz & Stegun 4.4.45).
fn fast_acos(x: f32) -> f32 {
    let a = min(abs(x), 1.0);
    let p = ((-0.0187293 * a + 0.074261) * a - 0.2121144) * a + 1.5707963267948966;
    let r = p * sqrt(1.0 - a);
    if (x < 0.0) {
        return 3.141592653589793 - r;
    }
    return r;
}

// PhaseSlice::axis: index and fraction of x (in entries) on n entries.
fn axis(x: f32, n: f32) -> vec2f {
    let f = min(max(x, 0.0), n - 1.0);
    let i = min(floor(f), n - 2.0);
    return vec2f(i, f - i);
}

// PhaseSlice::angle: cos θ located on the table's angle axis.
fn angle(cos_theta: f32) -> vec2f {
    return axis(fast_acos(cos_theta) * ((I.slice.x - 1.0) / 3.141592653589793), I.slice.x);
}

// PhaseSlice::lookup_at: 4π L̄o at a located angle and optical radius tau.
fn lookup_at(ia: vec2f, tau: f32) -> f32 {
    let n_tau = u32(I.slice.y);
    let jt = axis(tau * I.slice.z, I.slice.y);
    let k = u32(ia.x) * n_tau + u32(jt.x);
    let a = slice_values[k] + jt.y * (slice_values[k + 1u] - slice_values[k]);
    let b = slice_values[k + n_tau] + jt.y * (slice_values[k + n_tau + 1u] - slice_values[k + n_tau]);
    return a + ia.y * (b - a);
}

// Lighting::highlight times visibility and opacity, per channel.
fn highlight_of(n: vec3f, dir: vec3f, view: vec3f, vis: f32, alpha: f32) -> f32 {
    let gl = length(n);
    if (gl < 1e-3) {
        return 0.0;
    }
    let nn = n * (1.0 / gl);
    return highlight(abs(dot(nn, half_dir(-dir, view)))) * vis * alpha;
}

// The transmittance r behind the ray's front: History::at over the
// segments a second cursor classifies again (see the file's comment).
struct Lag {
    k: i32,
    trans: f32,
    // The last visible segment it passed: [ta, tb] and T before and after.
    seg: vec4f,
    has: bool,
}

fn lag_at(r: PixelRay, lag: ptr<function, Lag>, t: f32) -> f32 {
    if (t <= r.t0) {
        return 1.0;
    }
    loop {
        let k = (*lag).k;
        if (k >= r.k_hi) {
            break;
        }
        let s = segment(r, k);
        if (s.x > t) {
            break;
        }
        if (s.y > s.x) {
            let e = classify_step(r, s);
            if (e.w > 0.0) {
                let before = (*lag).trans;
                (*lag).trans = before * (1.0 - e.w);
                (*lag).seg = vec4f(s.x, s.y, before, (*lag).trans);
                (*lag).has = true;
            }
        }
        (*lag).k = skip_to(r, k + 1, false);
    }
    let g = (*lag).seg;
    if ((*lag).has && t < g.y) {
        return g.z + (g.w - g.z) * ((t - g.x) / (g.y - g.x));
    }
    return (*lag).trans;
}

@compute @workgroup_size(8, 8)
fn illuminated(@builtin(global_invocation_id) gid: vec3u) {
    if (!in_region(gid)) {
        return;
    }
    let flags = P.region.w;
    let r = ray_of(gid);
    if (!r.hit) {
        write_pixel(gid, vec3f(0.0), 1.0);
        return;
    }
    let view = -r.dir;
    let stop_at = P.up.w;
    let model = I.counts.y;
    let nl = I.counts.x;
    let radius = I.field_lo.w;
    let albedo = I.field_inv.w;
    let scatter = albedo > 0.0;
    let emit = (1.0 - albedo) * I.occ_inv.w;
    let lagging = model == AMBIENT && scatter;
    let shaded = (flags & SHADED) != 0u;
    // A directional light's angle to the ray, located once.
    var angles: array<vec2f, 8>;
    if (model == AMBIENT) {
        for (var l = 0u; l < nl; l++) {
            angles[l] = angle(dot(I.light_pos[l].xyz, view));
        }
    }
    var lag: Lag;
    lag.k = r.k_lo;
    lag.trans = 1.0;
    lag.has = false;
    var rgb = vec3f(0.0);
    var trans = 1.0;
    var k = skip_to(r, r.k_lo, false);
    loop {
        if (k >= r.k_hi) {
            break;
        }
        let s = segment(r, k);
        if (s.y > s.x) {
            let e = classify_step(r, s);
            if (e.w > 0.0) {
                let p = r.origin + r.dir * s.x;
                var n = vec3f(0.0);
                if (shaded) {
                    n = normal(r.ro + r.rd * s.x);
                }
                var scattered = vec3f(0.0);
                var own = vec3f(0.0);
                var t_out = trans;
                if (model == AO) {
                    let c = cell_in(I.field_dims, I.field_lo.xyz, I.field_inv.xyz, p);
                    own = e.xyz * lerp_field(c, 0u, 0u);
                    if (shaded) {
                        own = shade(own, e.w, n, view);
                    }
                } else {
                    let c = cell_in(I.field_dims, I.field_lo.xyz, I.field_inv.xyz, p);
                    var tau = 0.0;
                    if (model == AMBIENT) {
                        tau = lerp_field(c, 0u, 0u);
                        if (scatter) {
                            t_out = lag_at(r, &lag, s.x - radius);
                        }
                    }
                    for (var l = 0u; l < nl; l++) {
                        let dir = travel(l, p);
                        let color = I.light_color[l].xyz;
                        var v: f32;
                        if (model == AMBIENT) {
                            v = lerp_field(c, 1u + l, 0u);
                            if (scatter) {
                                var ia = angles[l];
                                if (I.light_pos[l].w != 0.0) {
                                    ia = angle(dot(dir, view));
                                }
                                scattered += lookup_at(ia, tau) * v * color;
                            }
                        } else {
                            v = lerp_field(c, l, 0u);
                            if (scatter) {
                                scattered += FOUR_PI * hg(dot(dir, view), I.slice.w) * v * color;
                            }
                        }
                        if (shaded) {
                            own += highlight_of(n, dir, view, v, e.w) * color;
                        }
                    }
                    if (model == AMBIENT && I.counts.z != 0u) {
                        let co = cell_in(I.occ_dims, I.occ_lo.xyz, I.occ_inv.xyz, p);
                        own += e.xyz * (I.occ_lo.w * lerp_field(co, 0u, 1u));
                    }
                }
                let before = trans;
                rgb += t_out * albedo * e.xyz * scattered + before * (emit * e.xyz + own);
                trans *= 1.0 - e.w;
                if (lagging) {
                    // Stop when what later samples read (r behind them) is negligible.
                    if (lag_at(r, &lag, s.y - radius) <= stop_at) {
                        break;
                    }
                } else if (trans <= stop_at) {
                    break;
                }
            }
        }
        k = skip_to(r, k + 1, false);
    }
    write_pixel(gid, rgb, trans);
}
