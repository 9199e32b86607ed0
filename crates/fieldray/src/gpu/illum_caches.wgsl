// The illumination models' caches built on the GPU (illum/mod.rs,
// illum/sat.rs): σ_t per voxel, box averages (Eq. 4.8), the occlusion of
// nested shells, the shadow model's transmittance, the ambient model's tube
// marching (Eqs. 4.10–4.12) and its per-sample view. One thread per lattice
// point; each kernel is the CPU's loop body, in float32.

// A lattice over the volume's box: points lo + i * sp.
struct Lattice {
    dims: vec4u,  // nx, ny, nz, channels
    lo: vec4f,
    inv: vec4f,   // 1 / sp
    sp: vec4f,
}

struct Job {
    out: Lattice,   // the lattice written
    src: Lattice,   // the lattice read
    a: vec4f,       // per kernel (see each)
    u: vec4u,       // per kernel in x and y; z, w: the chunk's end and start
    box_lo: vec4f,  // the volume's box (world): where light enters
    box_hi: vec4f,
    light_pos: array<vec4f, 8>,  // point: position, w = 1; directional: unit travel, w = 0
}

@group(0) @binding(0) var<uniform> J: Job;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> aux: array<f32>;
@group(0) @binding(3) var<storage, read_write> dst: array<f32>;
@group(0) @binding(4) var volume: texture_3d<f32>;

// The lattice point of this thread: the job's chunk of points starts at
// u.w and ends before u.z, its workgroups of 64 laid out row by row.
fn point_index(gid: vec3u, nwg: vec3u) -> u32 {
    return J.u.w + gid.y * nwg.x * 64u + gid.x;
}

fn position(l: Lattice, i: u32) -> vec3f {
    let x = i % l.dims.x;
    let y = (i / l.dims.x) % l.dims.y;
    let z = i / (l.dims.x * l.dims.y);
    return l.lo.xyz + vec3f(f32(x), f32(y), f32(z)) * l.sp.xyz;
}

// Field::sample of channel ch of src (on J.src, channels per point) at p.
fn sample_src(p: vec3f, ch: u32, channels: u32) -> f32 {
    let c = cell_in(vec4u(J.src.dims.xyz, channels), J.src.lo.xyz, J.src.inv.xyz, p);
    var v: array<f32, 8>;
    for (var k = 0u; k < 8u; k++) {
        v[k] = src[c.base + ch + corner(c, k)];
    }
    return lerp8(v, c.a);
}

// The same of aux on J.out (the radiance per light, for the ambient
// model's view).
fn sample_aux(p: vec3f, ch: u32, channels: u32) -> f32 {
    let c = cell_in(vec4u(J.out.dims.xyz, channels), J.out.lo.xyz, J.out.inv.xyz, p);
    var v: array<f32, 8>;
    for (var k = 0u; k < 8u; k++) {
        v[k] = aux[c.base + ch + corner(c, k)];
    }
    return lerp8(v, c.a);
}

fn travel(l: u32, p: vec3f) -> vec3f {
    return travel_of(J.light_pos[l], p);
}

// SceneLight::start: where light reaching p enters the box (or the point
// light itself, inside it).
fn light_start(l: u32, p: vec3f) -> vec3f {
    let back = -travel(l, p);
    var t0 = 0.0;
    var t1 = 3.4e38;
    var hit = true;
    for (var a = 0; a < 3; a++) {
        let o = p[a];
        let d = back[a];
        if (d == 0.0) {
            if (o < J.box_lo[a] || o > J.box_hi[a]) {
                hit = false;
            }
            continue;
        }
        let inv = 1.0 / d;
        let ta = (J.box_lo[a] - o) * inv;
        let tb = (J.box_hi[a] - o) * inv;
        t0 = max(t0, min(ta, tb));
        t1 = min(t1, max(ta, tb));
        if (t0 > t1) {
            hit = false;
        }
    }
    var exit = 0.0;
    if (hit) {
        exit = t1;
    }
    let q = J.light_pos[l];
    if (q.w != 0.0) {
        return p + back * min(exit, length(q.xyz - p));
    }
    return p + back * exit;
}

// σ_t per voxel: the transfer function's table (aux: its σ_t column; a:
// lo, entries per unit, entries, texel -> value) at each voxel's value.
@compute @workgroup_size(64)
fn extinction(@builtin(global_invocation_id) gid: vec3u, @builtin(num_workgroups) nwg: vec3u) {
    let i = point_index(gid, nwg);
    if (i >= J.u.z) {
        return;
    }
    let d = J.out.dims;
    let at = vec3i(vec3u(i % d.x, (i / d.x) % d.y, i / (d.x * d.y)));
    let s = textureLoad(volume, at, 0).r * J.a.w;
    let n = J.a.z;
    let f = min(max((s - J.a.x) * J.a.y, 0.0), n - 1.0);
    let k = u32(min(floor(f), n - 2.0));
    let w = f - f32(k);
    dst[i] = aux[k] + w * (aux[k + 1u] - aux[k]);
}

// sat::filter_axis along axis u.x: the integral over [i + 1/2 - h, i + 1/2 + h]
// (voxels; a.x = h) of the field taken constant per cell, times a.y.
@compute @workgroup_size(64)
fn box_axis(@builtin(global_invocation_id) gid: vec3u, @builtin(num_workgroups) nwg: vec3u) {
    let i = point_index(gid, nwg);
    if (i >= J.u.z) {
        return;
    }
    let d = J.out.dims;
    let c = vec3u(i % d.x, (i / d.x) % d.y, i / (d.x * d.y));
    let axis = J.u.x;
    let n = d[axis];
    var stride = 1u;
    if (axis == 1u) {
        stride = d.x;
    } else if (axis == 2u) {
        stride = d.x * d.y;
    }
    let line = i - c[axis] * stride;
    let h = J.a.x;
    let u_lo = clamp(f32(c[axis]) + 0.5 - h, 0.0, f32(n));
    let u_hi = clamp(f32(c[axis]) + 0.5 + h, 0.0, f32(n));
    let i_lo = min(u32(u_lo), n - 1u);
    let i_hi = min(u32(u_hi), n - 1u);
    // prefix(u) = Σ_{m < i} v_m + (u - i) v_i, i = min(floor u, n - 1).
    var sum = 0.0;
    for (var m = i_lo; m < i_hi; m++) {
        sum += src[line + m * stride];
    }
    sum += (u_hi - f32(i_hi)) * src[line + i_hi * stride] - (u_lo - f32(i_lo)) * src[line + i_lo * stride];
    dst[i] = sum * J.a.y;
}

// One shell of the occlusion (Schlegel et al.): dst += shell mean * a.z,
// the shell's mean from the box means (src: this box, a.x its volume; aux:
// the inner box, a.y its volume).
@compute @workgroup_size(64)
fn shell(@builtin(global_invocation_id) gid: vec3u, @builtin(num_workgroups) nwg: vec3u) {
    let i = point_index(gid, nwg);
    if (i >= J.u.z) {
        return;
    }
    dst[i] += (src[i] * J.a.x - aux[i] * J.a.y) / (J.a.x - J.a.y) * J.a.z;
}

// exp(-depth) in place.
@compute @workgroup_size(64)
fn transmit(@builtin(global_invocation_id) gid: vec3u, @builtin(num_workgroups) nwg: vec3u) {
    let i = point_index(gid, nwg);
    if (i >= J.u.z) {
        return;
    }
    dst[i] = exp(-dst[i]);
}

// The out lattice's points sampled from the one-channel src lattice.
@compute @workgroup_size(64)
fn resample(@builtin(global_invocation_id) gid: vec3u, @builtin(num_workgroups) nwg: vec3u) {
    let i = point_index(gid, nwg);
    if (i >= J.u.z) {
        return;
    }
    dst[i] = sample_src(position(J.out, i), 0u, 1u);
}

// illum::transmittance from each light's start to the point through the
// σ_t voxels (src): the midpoint rule in steps of at most a.x, stopping
// below 1e-4. u.x lights.
@compute @workgroup_size(64)
fn shadow(@builtin(global_invocation_id) gid: vec3u, @builtin(num_workgroups) nwg: vec3u) {
    let i = point_index(gid, nwg);
    if (i >= J.u.z) {
        return;
    }
    let p = position(J.out, i);
    let nl = J.u.x;
    for (var l = 0u; l < nl; l++) {
        let start = light_start(l, p);
        let d = p - start;
        let len = length(d);
        var t = 1.0;
        if (len > 0.0) {
            let n = max(ceil(len / J.a.x), 1.0);
            let dt = len / n;
            let first = start + d * (0.5 / n);
            let step = d * (1.0 / n);
            var depth = 0.0;
            let steps = u32(n);
            for (var k = 0u; k < steps; k++) {
                depth += sample_src(first + step * f32(k), 0u, 1u);
                if (depth * dt > 9.2) {
                    break;
                }
            }
            if (depth * dt > 9.2) {
                t = 0.0;
            } else {
                t = exp(-depth * dt);
            }
        }
        dst[i * nl + l] = t;
    }
}

// PhaseSlice::forward (aux: the factor per τ entry; a.z entries per unit,
// a.w entries).
fn forward(tau: f32) -> f32 {
    let n = J.a.w;
    let f = min(max(tau * J.a.z, 0.0), n - 1.0);
    let j = u32(min(floor(f), n - 2.0));
    let w = f - f32(j);
    return aux[j] + w * (aux[j + 1u] - aux[j]);
}

// illum::tube_march from each light's start to the point through the
// ambient extinction (src, on the out lattice): steps of a.x = 2r, each
// keeping the forward fraction at optical radius a.y σ̄_t. u.x lights.
@compute @workgroup_size(64)
fn tube(@builtin(global_invocation_id) gid: vec3u, @builtin(num_workgroups) nwg: vec3u) {
    let i = point_index(gid, nwg);
    if (i >= J.u.z) {
        return;
    }
    let x = position(J.out, i);
    let nl = J.u.x;
    let step = J.a.x;
    let radius = J.a.y;
    for (var l = 0u; l < nl; l++) {
        let x0 = light_start(l, x);
        let d = x - x0;
        let dist = length(d);
        var out = 1.0;
        if (dist > 0.0) {
            let dir = d * (1.0 / dist);
            let f = dist / step;
            let k = u32(floor(f));
            let eta = f - f32(k);
            var lf = 1.0;
            var dark = false;
            for (var s = 0u; s < k; s++) {
                lf *= forward(radius * sample_src(x0 + dir * (f32(s) * step), 0u, 1u));
                if (lf < 1e-6) {
                    dark = true;
                    break;
                }
            }
            if (dark) {
                out = 0.0;
            } else {
                let next = lf * forward(radius * sample_src(x0 + dir * (f32(k) * step), 0u, 1u));
                out = (1.0 - eta) * lf + eta * next;
            }
        }
        dst[i * nl + l] = out;
    }
}

// The ambient model's per-sample view: [a.y σ̄_t (src), L̄_d of each light
// (aux, u.x channels on the out lattice) where its ray enters the sphere of
// radius a.y around the point].
@compute @workgroup_size(64)
fn view(@builtin(global_invocation_id) gid: vec3u, @builtin(num_workgroups) nwg: vec3u) {
    let i = point_index(gid, nwg);
    if (i >= J.u.z) {
        return;
    }
    let p = position(J.out, i);
    let nl = J.u.x;
    let radius = J.a.y;
    let ch = nl + 1u;
    dst[i * ch] = radius * sample_src(p, 0u, 1u);
    for (var l = 0u; l < nl; l++) {
        dst[i * ch + 1u + l] = sample_aux(p - travel(l, p) * radius, l, nl);
    }
}
