// Lattices and lights as the illumination kernels read them (prepended to
// illum.wgsl and illum_caches.wgsl).

// grid::cell_in on a lattice from its origin lo (dims.w channels per
// point): the first corner's index and the fractions, clamped.
struct Cell {
    base: u32,
    a: vec3f,
    // Strides of x, y, z.
    s: vec3u,
}

fn cell_in(dims: vec4u, lo: vec3f, inv: vec3f, p: vec3f) -> Cell {
    let n = vec3f(dims.xyz);
    let f = clamp((p - lo) * inv, vec3f(0.0), n - 1.0);
    let i = min(vec3u(f), dims.xyz - 2u);
    var c: Cell;
    c.base = ((i.z * dims.y + i.y) * dims.x + i.x) * dims.w;
    c.a = f - vec3f(i);
    c.s = vec3u(dims.w, dims.x * dims.w, dims.x * dims.y * dims.w);
    return c;
}

// The offset of corner k (bits: x, y, z) from the cell's first.
fn corner(c: Cell, k: u32) -> u32 {
    return (k & 1u) * c.s.x + ((k >> 1u) & 1u) * c.s.y + (k >> 2u) * c.s.z;
}

// Field::sample's nested lerps along x, y, z of the eight corners.
fn lerp8(v: array<f32, 8>, a: vec3f) -> f32 {
    let c00 = v[0] + a.x * (v[1] - v[0]);
    let c10 = v[2] + a.x * (v[3] - v[2]);
    let c01 = v[4] + a.x * (v[5] - v[4]);
    let c11 = v[6] + a.x * (v[7] - v[6]);
    let c0 = c00 + a.y * (c10 - c00);
    let c1 = c01 + a.y * (c11 - c01);
    return c0 + a.z * (c1 - c0);
}

// SceneLight::travel: the direction of a light's rays at p (q: a point
// light's position with w = 1, a directional light's unit travel with w = 0).
fn travel_of(q: vec4f, p: vec3f) -> vec3f {
    if (q.w == 0.0) {
        return q.xyz;
    }
    let d = p - q.xyz;
    let l2 = dot(d, d);
    if (l2 > 0.0) {
        return d * (1.0 / sqrt(l2));
    }
    return vec3f(0.0, 0.0, -1.0);
}
