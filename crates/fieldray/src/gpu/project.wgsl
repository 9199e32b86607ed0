// The tomography projector of thesis ch. 7.5 (tomo/mod.rs), one thread per
// pixel: the pixel's ray, its Amanatides–Woo cell walk with every face
// crossing computed from the face's integer coordinate (`Walker`), and the
// exact integral of the trilinear basis over each ray–cell segment
// (Eq. 7.5, `cell_weights`). The forward pass sums per ray; the adjoint
// adds each ray's share into the voxels with atomic additions in 64-bit
// fixed point (project.rs), so both see the same matrix entries and
// <Mx, y> = <x, Mᵀy> to rounding.

struct Params {
    dims: vec4i,      // samples along x, y, z; channels
    offset: vec4i,    // the sub-volume's first sample in the whole volume
    open_top: vec4u,  // the grid continues above x, y, z; views
    image: vec4u,     // rows, columns
    centre: vec4f,    // the whole volume's centre; w: pixel size (voxels)
    lo: vec4f,        // the (sub-)volume's box; w: eye distance (0: parallel)
    hi: vec4f,
    scale: vec4i,     // the adjoint's fixed point per channel: 2^scale
}

@group(0) @binding(0) var<uniform> P: Params;
// Per view: ray direction, image right, image up.
@group(0) @binding(1) var<storage, read> frames: array<vec4f>;

const BIG: f32 = 3.0e38;

struct Walk {
    o: vec3f,
    d: vec3f,
    inv: vec3f,
    cell: vec3i,
    step: vec3i,
    lo: vec3f,
    hi: vec3f,
    last: vec3i,
    stride: vec3i,
    index: i32,
    ok: bool,
}

fn face(w: Walk, c: i32, a: i32) -> f32 {
    return (f32(c + P.offset[a]) - w.o[a]) * w.inv[a];
}

fn near_far(c: i32, s: i32) -> vec2i {
    if (s > 0) {
        return vec2i(c, c + 1);
    }
    return vec2i(c + 1, c);
}

// The pixel's ray: origin on the plane through the centre, unit direction.
fn pixel_ray(view: u32, row: u32, col: u32) -> array<vec3f, 2> {
    let d = frames[3u * view].xyz;
    let right = frames[3u * view + 1u].xyz;
    let up = frames[3u * view + 2u].xyz;
    let px = P.centre.w;
    let x = (f32(col) - (f32(P.image.y) - 1.0) / 2.0) * px;
    let y = ((f32(P.image.x) - 1.0) / 2.0 - f32(row)) * px;
    let across = right * x + up * y;
    var dir = d;
    if (P.lo.w > 0.0) {
        dir = normalize(across + d * P.lo.w);
    }
    return array<vec3f, 2>(P.centre.xyz + across, dir);
}

// Walker::start over the whole (sub-)volume, from the ray's span in the box.
fn start(o: vec3f, d: vec3f) -> Walk {
    var w: Walk;
    w.ok = false;
    // Projector::span
    var t0 = -BIG;
    var t1 = BIG;
    for (var a = 0; a < 3; a++) {
        if (d[a] == 0.0) {
            if (o[a] < P.lo[a] || o[a] > P.hi[a]) {
                return w;
            }
        } else {
            let ta = (P.lo[a] - o[a]) / d[a];
            let tb = (P.hi[a] - o[a]) / d[a];
            t0 = max(t0, min(ta, tb));
            t1 = min(t1, max(ta, tb));
        }
    }
    if (!(t1 > t0)) {
        return w;
    }
    w.o = o;
    w.d = d;
    let cells = P.dims.xyz - 1;
    w.last = cells - 1;
    w.stride = vec3i(1, P.dims.x, P.dims.x * P.dims.y * P.dims.w);
    let probe = t0 + 0.5 * min(t1 - t0, 1e-3);
    w.lo = vec3f(-BIG);
    w.hi = vec3f(BIG);
    w.inv = vec3f(0.0);
    w.step = vec3i(0);
    for (var a = 0; a < 3; a++) {
        var p = o[a];
        if (d[a] != 0.0) {
            p = o[a] + d[a] * probe;
        }
        if (d[a] == 0.0 && P.open_top[a] != 0u && p >= f32(cells[a] + P.offset[a])) {
            return w; // in the top face, which the sub-volume above owns
        }
        w.cell[a] = clamp(i32(floor(p)) - P.offset[a], 0, w.last[a]);
        if (d[a] != 0.0) {
            w.inv[a] = 1.0 / d[a];
            w.step[a] = select(-1, 1, d[a] > 0.0);
            let nf = near_far(w.cell[a], w.step[a]);
            w.lo[a] = face(w, nf.x, a);
            w.hi[a] = face(w, nf.y, a);
        }
    }
    // Back up to the cell that contains t0 (the probe may lie past tiny
    // first cells), so that every walk sees the same cells.
    for (var i = 0; i < 3; i++) {
        if (max(w.lo.x, max(w.lo.y, w.lo.z)) <= t0) {
            break;
        }
        var a = 2;
        if (w.lo.x >= w.lo.y && w.lo.x >= w.lo.z) {
            a = 0;
        } else if (w.lo.y >= w.lo.z) {
            a = 1;
        }
        let c = w.cell[a] - w.step[a];
        if (c < 0 || c > w.last[a]) {
            break;
        }
        w.cell[a] = c;
        w.hi[a] = w.lo[a];
        w.lo[a] = face(w, near_far(c, w.step[a]).x, a);
    }
    w.index = w.cell.x + w.cell.y * w.stride.y + w.cell.z * w.stride.z;
    w.ok = true;
    return w;
}

// cell_weights: the eight corners' trilinear factors integrated over the
// segment from local point e in direction d of length l (lane cx + 2cy + 4cz).
fn weights(e: vec3f, d: vec3f, l: f32) -> array<f32, 8> {
    var out: array<f32, 8>;
    for (var n = 0u; n < 8u; n++) {
        var p: vec3f;
        var q: vec3f;
        for (var a = 0u; a < 3u; a++) {
            if (((n >> a) & 1u) == 1u) {
                p[a] = e[a];
                q[a] = d[a];
            } else {
                p[a] = 1.0 - e[a];
                q[a] = -d[a];
            }
        }
        let pxy = p.x * p.y;
        let qxy = q.x * q.y;
        let mixed = q.x * p.y + p.x * q.y;
        let c0 = pxy * p.z;
        let c1 = mixed * p.z + pxy * q.z;
        let c2 = mixed * q.z + qxy * p.z;
        let c3 = qxy * q.z;
        out[n] = l * (c0 + l * (c1 * 0.5 + l * (c2 * (1.0 / 3.0) + l * (c3 * 0.25))));
    }
    return out;
}

// One step of Walker::run: the current cell's segment (length <= 0: none),
// then across the nearest face (ties: lowest axis); false past the grid.
struct Segment {
    index: i32,
    e: vec3f,
    l: f32,
}

fn segment(w: Walk) -> Segment {
    var s: Segment;
    let t_in = max(w.lo.x, max(w.lo.y, w.lo.z));
    let t_out = min(w.hi.x, min(w.hi.y, w.hi.z));
    s.index = w.index;
    s.l = t_out - t_in;
    s.e = clamp(w.o + w.d * t_in - vec3f(w.cell + P.offset.xyz), vec3f(0.0), vec3f(1.0));
    return s;
}

fn advance(w: ptr<function, Walk>) -> bool {
    let hi = (*w).hi;
    var a = 2;
    if (hi.x <= hi.y && hi.x <= hi.z) {
        a = 0;
    } else if (hi.y <= hi.z) {
        a = 1;
    }
    (*w).cell[a] += (*w).step[a];
    let c = (*w).cell[a];
    if ((*w).step[a] == 0 || c < 0 || c > (*w).last[a]) {
        return false;
    }
    (*w).index += (*w).step[a] * (*w).stride[a];
    (*w).lo[a] = hi[a];
    (*w).hi[a] = face(*w, near_far(c, (*w).step[a]).y, a);
    return true;
}

// Offsets of a cell's corners from its first voxel (lane cx + 2cy + 4cz).
fn corner(n: u32) -> i32 {
    let pl = P.dims.x * P.dims.y * P.dims.w;
    return i32(n & 1u) + i32((n >> 1u) & 1u) * P.dims.x + i32((n >> 2u) & 1u) * pl;
}

// The index of channel c of pixel (view, row, col): [view][row][channel][col].
fn pixel_index(view: u32, row: u32, c: u32, col: u32) -> u32 {
    return ((view * P.image.x + row) * u32(P.dims.w) + c) * P.image.y + col;
}

//PASS//
