// Emission–absorption ray casting (thesis ch. 2.2.4, 2.3.2), one thread per
// pixel: the CPU renderer's ray (render/ray.rs), sample lattice and
// compositing (render/ea.rs), per-step table or pre-integration
// (transfer.rs) and Blinn–Phong (render/shading.rs), in float32. Blocks the
// occupancy texture marks empty are leapt over; only segments that add
// nothing are skipped (a pre-integrated one only where every block its
// front and back span is empty), so the image does not change.

struct Params {
    eye: vec4f,       // w: half height of the image plane
    forward: vec4f,   // w: aspect (width / height)
    right: vec4f,     // w: dt, the sample distance (world)
    up: vec4f,        // w: 1 - early termination
    lo: vec4f,        // the volume's box (world); w: exposure
    hi: vec4f,        // w: texel -> sample value
    spacing: vec4f,   // w: the table's first scalar
    bg: vec4f,        // premultiplied background
    table: vec4f,     // scale (entries per unit scalar), entries - 1, ambient, diffuse
    shade: vec4f,     // specular, shininess
    light_dir: array<vec4f, 8>,    // unit vectors toward the lights
    light_color: array<vec4f, 8>,
    image: vec4u,     // width, height, region x0, y0
    region: vec4u,    // region width, height, lights, flags
    dims: vec4u,      // samples along x, y, z; the jitter seed's hash
    blocks: vec4u,    // cells per block
}

const ORTHO: u32 = 1u;
const JITTER: u32 = 2u;
const SHADED: u32 = 4u;
const HEAD_LIGHT: u32 = 8u;
const SKIP: u32 = 16u;
const PREINT: u32 = 32u;

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var volume: texture_3d<f32>;
@group(0) @binding(2) var linear: sampler;
@group(0) @binding(3) var table: texture_2d<f32>;
@group(0) @binding(4) var normals: texture_3d<f32>;
@group(0) @binding(5) var occupancy: texture_3d<u32>;
@group(0) @binding(6) var<storage, read_write> pixels: array<vec4f>;

// rng::pcg_hash
fn pcg_hash(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

//SAMPLE//


// StepLut::lookup: linear between entries, clamped at both ends.
fn step_entry(s: f32) -> vec4f {
    let last = P.table.y;
    let f = min(max((s - P.spacing.w) * P.table.x, 0.0), last);
    let i = min(i32(f), i32(last) - 1);
    let w = f - f32(i);
    let a = textureLoad(table, vec2i(i, 0), 0);
    let b = textureLoad(table, vec2i(i + 1, 0), 0);
    return a + w * (b - a);
}

// PreintTable::lookup: bilinear; row = front value, column = back value.
fn preint_entry(sf: f32, sb: f32) -> vec4f {
    let last = P.table.y;
    let fx = clamp((sf - P.spacing.w) * P.table.x, 0.0, last);
    let fy = clamp((sb - P.spacing.w) * P.table.x, 0.0, last);
    let i = min(i32(fx), i32(last) - 1);
    let j = min(i32(fy), i32(last) - 1);
    let wx = fx - f32(i);
    let wy = fy - f32(j);
    let a = textureLoad(table, vec2i(j, i), 0);
    let b = textureLoad(table, vec2i(j + 1, i), 0);
    let c = textureLoad(table, vec2i(j, i + 1), 0);
    let e = textureLoad(table, vec2i(j + 1, i + 1), 0);
    let top = a + wy * (b - a);
    let bot = c + wy * (e - c);
    return top + wx * (bot - top);
}

// transfer::rescale_segment: a clipped segment's opacity for its length.
fn rescale(e: vec4f, len: f32, full: f32) -> vec4f {
    if (len >= full * 0.9999 || e.w <= 0.0) {
        return e;
    }
    let a2 = 1.0 - pow(1.0 - min(e.w, 0.999999), len / full);
    return vec4f(e.xyz * (a2 / e.w), a2);
}

// V3::normalized of a + b: a zero vector stays zero (a light shining
// straight at the eye has no half vector; normalize() would give NaN).
fn half_dir(a: vec3f, b: vec3f) -> vec3f {
    let h = a + b;
    let l = length(h);
    if (l > 0.0) {
        return h * (1.0 / l);
    }
    return h;
}

// A texel as the CPU reads the sample: unorm texels scaled back to their
// integers exactly (a GPU may convert unorm to float by a reciprocal
// multiply, off by an ulp; the interval model compares values exactly).
fn texel_value(t: f32) -> f32 {
    if (P.hi.w == 1.0) {
        return t;
    }
    return round(t * P.hi.w);
}

fn highlight(x: f32) -> f32 {
    return P.shade.x * pow(clamp(x, 1e-30, 1.0), P.shade.y);
}

// Lighting::shade: two-sided Blinn–Phong; flat regions keep their colour.
fn shade(c: vec3f, alpha: f32, dir: vec3f, view: vec3f) -> vec3f {
    let gl = length(dir);
    if (gl < 1e-3) {
        return c;
    }
    let n = dir * (1.0 / gl);
    var diffuse = vec3f(P.table.z);
    var spec = vec3f(0.0);
    if ((P.region.w & HEAD_LIGHT) != 0u) {
        let nv = abs(dot(n, view));
        diffuse += vec3f(nv * P.table.w);
        spec += vec3f(highlight(nv));
    }
    for (var l = 0u; l < P.region.z; l++) {
        let to_light = P.light_dir[l].xyz;
        let color = P.light_color[l].xyz;
        diffuse += abs(dot(n, to_light)) * P.table.w * color;
        spec += highlight(abs(dot(n, half_dir(to_light, view)))) * color;
    }
    return c * diffuse + alpha * spec;
}

// The block occupancy (L∞ distance to the nearest visible block) at voxel
// coordinates u, and the block itself.
fn block_of(u: vec3f) -> vec3i {
    let n = vec3i(P.dims.xyz);
    let cell = clamp(vec3i(floor(u)), vec3i(0), n - 2);
    return cell / i32(P.blocks.x);
}

// Whether a pre-integrated segment from block b0 to block b1 adds nothing:
// every block of their bounding box is empty (a segment spanning more than
// two blocks along an axis is always taken).
fn empty_between(b0: vec3i, b1: vec3i) -> bool {
    let lo = min(b0, b1);
    let hi = max(b0, b1);
    if (any(hi - lo > vec3i(1))) {
        return false;
    }
    for (var z = lo.z; z <= hi.z; z++) {
        for (var y = lo.y; y <= hi.y; y++) {
            for (var x = lo.x; x <= hi.x; x++) {
                if (textureLoad(occupancy, vec3i(x, y, z), 0).r == 0u) {
                    return false;
                }
            }
        }
    }
    return true;
}

// A pixel's ray (Camera::ray through its centre) clipped to the volume's
// box, its sample lattice t_base + k dt and its voxel-space form.
struct PixelRay {
    origin: vec3f,
    dir: vec3f,
    ro: vec3f,      // the ray in voxel coordinates, world parameter t
    rd: vec3f,
    t0: f32,
    t1: f32,
    t_base: f32,
    k_lo: i32,
    k_hi: i32,
    hit: bool,
}

fn pixel_ray(x: u32, y: u32) -> PixelRay {
    var r: PixelRay;
    let flags = P.region.w;
    let w = f32(P.image.x);
    let h = f32(P.image.y);
    let sx = 2.0 * (f32(x) + 0.5) / w - 1.0;
    let sy = 1.0 - 2.0 * (f32(y) + 0.5) / h;
    let half = P.eye.w;
    let aspect = P.forward.w;
    r.origin = P.eye.xyz;
    r.dir = P.forward.xyz;
    if ((flags & ORTHO) != 0u) {
        r.origin = P.eye.xyz + P.right.xyz * (sx * half * aspect) + P.up.xyz * (sy * half);
    } else {
        r.dir = normalize(P.forward.xyz + P.right.xyz * (sx * half * aspect) + P.up.xyz * (sy * half));
    }
    r.hit = false;
    // Aabb::intersect with the volume's box.
    var t0 = 0.0;
    var t1 = 3.0e38;
    for (var a = 0; a < 3; a++) {
        let o = r.origin[a];
        let d = r.dir[a];
        if (d == 0.0) {
            if (o < P.lo[a] || o > P.hi[a]) {
                return r;
            }
            continue;
        }
        let inv = 1.0 / d;
        let ta = (P.lo[a] - o) * inv;
        let tb = (P.hi[a] - o) * inv;
        t0 = max(t0, min(ta, tb));
        t1 = min(t1, max(ta, tb));
        if (t0 > t1) {
            return r;
        }
    }
    r.hit = true;
    let dt = P.right.w;
    var t_base = t0;
    if ((flags & JITTER) != 0u) {
        let hsh = pcg_hash((y * P.image.x + x) ^ P.dims.w);
        let u = f32(hsh >> 8u) * (1.0 / 16777216.0);
        t_base = t0 - (1.0 - u) * dt;
    }
    r.t0 = t0;
    r.t1 = t1;
    r.t_base = t_base;
    r.ro = (r.origin - P.lo.xyz) / P.spacing.xyz;
    r.rd = r.dir / P.spacing.xyz;
    let inv_dt = 1.0 / dt;
    r.k_lo = max(i32(floor((t0 - t_base) * inv_dt)), 0);
    r.k_hi = i32(floor((t1 - t_base) * inv_dt)) + 1;
    if (t1 <= t0) {
        r.k_lo = r.k_hi;
    }
    return r;
}

// Whether this thread has a pixel of the region, and that pixel's ray.
fn in_region(gid: vec3u) -> bool {
    return gid.x < P.region.x && gid.y < P.region.y;
}

fn ray_of(gid: vec3u) -> PixelRay {
    return pixel_ray(P.image.z + gid.x, P.image.w + gid.y);
}

// The pixel: light gathered (scaled by the exposure) over the background.
fn write_pixel(gid: vec3u, rgb: vec3f, trans: f32) {
    let bg = P.bg;
    pixels[gid.y * P.region.x + gid.x] =
        vec4f(rgb * P.lo.w + trans * bg.xyz, (1.0 - trans) + trans * bg.w);
}

// Where a ray in voxel coordinates leaves the cube of blocks (of bs cells)
// within L∞ distance dist - 1 of block b: all empty, to be leapt over.
fn cube_exit(r: PixelRay, b: vec3i, dist: i32, bs: f32) -> f32 {
    let lo_v = vec3f(b - (dist - 1)) * bs;
    let hi_v = vec3f(b + dist) * bs;
    var t_exit = 3.0e38;
    for (var a = 0; a < 3; a++) {
        if (r.rd[a] > 0.0) {
            t_exit = min(t_exit, (hi_v[a] - r.ro[a]) / r.rd[a]);
        } else if (r.rd[a] < 0.0) {
            t_exit = min(t_exit, (lo_v[a] - r.ro[a]) / r.rd[a]);
        }
    }
    return t_exit;
}

// Segment k of the lattice, clipped to the box.
fn segment(r: PixelRay, k: i32) -> vec2f {
    let dt = P.right.w;
    return vec2f(max(r.t_base + f32(k) * dt, r.t0), min(r.t_base + f32(k + 1) * dt, r.t1));
}

// The first segment from k on that the occupancy does not leap over
// (k_hi past the end).
fn skip_to(r: PixelRay, k0: i32, preint: bool) -> i32 {
    var k = k0;
    if ((P.region.w & SKIP) == 0u) {
        return k;
    }
    let inv_dt = 1.0 / P.right.w;
    loop {
        if (k >= r.k_hi) {
            return k;
        }
        let s = segment(r, k);
        if (s.y <= s.x) {
            return k;
        }
        let b = block_of(r.ro + r.rd * s.x);
        let dist = i32(textureLoad(occupancy, b, 0).r);
        if (dist == 0 || (preint && !empty_between(b, block_of(r.ro + r.rd * s.y)))) {
            return k;
        }
        // Leap to the segment where the ray leaves the empty blocks.
        let t_exit = cube_exit(r, b, dist, f32(P.blocks.x));
        k = max(k + 1, i32(floor((min(t_exit, r.t1) - r.t_base) * inv_dt)));
    }
    return k;
}

// A segment's premultiplied colour and opacity by the per-step table,
// rescaled to its clipped length.
fn classify_step(r: PixelRay, s: vec2f) -> vec4f {
    let e = step_entry(value(r.ro + r.rd * s.x));
    if (e.w <= 0.0) {
        return e;
    }
    return rescale(e, s.y - s.x, P.right.w);
}

@compute @workgroup_size(8, 8)
fn main(@builtin(global_invocation_id) gid: vec3u) {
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
    let preint = (flags & PREINT) != 0u;
    var rgb = vec3f(0.0);
    var trans = 1.0;
    var k = skip_to(r, r.k_lo, preint);
    loop {
        if (k >= r.k_hi) {
            break;
        }
        let s = segment(r, k);
        if (s.y > s.x) {
            let u = r.ro + r.rd * s.x;
            var e: vec4f;
            if (preint) {
                e = preint_entry(value(u), value(r.ro + r.rd * s.y));
            } else {
                e = step_entry(value(u));
            }
            if (e.w > 0.0) {
                e = rescale(e, s.y - s.x, P.right.w);
                var c = e.xyz;
                if ((flags & SHADED) != 0u) {
                    c = shade(c, e.w, normal(u), view);
                }
                rgb += trans * c;
                trans *= 1.0 - e.w;
                if (trans <= stop_at) {
                    break;
                }
            }
        }
        k = skip_to(r, k + 1, preint);
    }
    write_pixel(gid, rgb, trans);
}
