// The multigrid V-cycle of poisson/multigrid.rs in float32, one thread per
// cell, one dispatch per step: red–black Gauss–Seidel half sweeps, the
// residual, the restriction (separable, scaled transpose of the
// prolongation) and the prolongation (cell-centred trilinear), on the
// level this bind group holds and the next coarser one. The host records a
// whole cycle into the command buffer of the PCG iterations it serves.

struct Level {
    fine: vec4u,     // cells along x, y, z; cells
    coarse: vec4u,   // of the next coarser level
    a: vec4f,        // 1/h² along x, y, z of this level
    maps: vec4u,     // offsets in `maps`: restriction y, z; prolongation x, y
    more: vec4u,     // prolongation z offset; workgroups along x over fine, coarse cells
}

struct Coeff {
    diag: f32,
    inv: f32,
    mask: f32,
    coupled: f32,
}

@group(0) @binding(0) var<uniform> L: Level;
@group(0) @binding(1) var<storage, read> codes: array<u32>;
@group(0) @binding(2) var<storage, read> coeff: array<Coeff, 256>;
// Per cell: the Dirichlet scaling's addition to the diagonal (coarse
// levels; zero elsewhere), and the Gauss–Seidel factor 1 / diagonal (zero
// where the CPU leaves the cell alone: it stays zero).
@group(0) @binding(3) var<storage, read> extra: array<f32>;
@group(0) @binding(4) var<storage, read> invd: array<f32>;
@group(0) @binding(5) var<storage, read_write> x: array<f32>;
@group(0) @binding(6) var<storage, read> b: array<f32>;
@group(0) @binding(7) var<storage, read_write> r: array<f32>;
@group(0) @binding(8) var<storage, read> codes_c: array<u32>;
@group(0) @binding(9) var<storage, read_write> bc: array<f32>;
@group(0) @binding(10) var<storage, read> xc: array<f32>;
// (index, weight) pairs: restriction x, y, z (four per coarse index), then
// prolongation x, y, z (two per fine index).
@group(0) @binding(11) var<storage, read> maps: array<vec2f>;

const WG: u32 = 256u;
const FLUID_BIT: u32 = 128u;

fn code_of(c: u32) -> u32 {
    return (codes[c >> 2u] >> ((c & 3u) * 8u)) & 255u;
}

fn coarse_code(c: u32) -> u32 {
    return (codes_c[c >> 2u] >> ((c & 3u) * 8u)) & 255u;
}

fn index(wg: vec3u, lid: u32, groups: u32) -> u32 {
    return (wg.y * groups + wg.x) * WG + lid;
}

// Σ of the in-grid neighbours' x, weighted by 1/h² (-x, +x, -y, +y, -z, +z).
fn neighbours(c: u32) -> f32 {
    let nx = L.fine.x;
    let ny = L.fine.y;
    let ix = c % nx;
    let iy = (c / nx) % ny;
    let iz = c / (nx * ny);
    let sz = nx * ny;
    var s = 0.0;
    if (ix > 0u) { s += L.a.x * x[c - 1u]; }
    if (ix + 1u < nx) { s += L.a.x * x[c + 1u]; }
    if (iy > 0u) { s += L.a.y * x[c - nx]; }
    if (iy + 1u < ny) { s += L.a.y * x[c + nx]; }
    if (iz > 0u) { s += L.a.z * x[c - sz]; }
    if (iz + 1u < L.fine.z) { s += L.a.z * x[c + sz]; }
    return s;
}

fn parity(c: u32) -> u32 {
    let nx = L.fine.x;
    let ny = L.fine.y;
    return (c % nx + (c / nx) % ny + c / (nx * ny)) & 1u;
}

@compute @workgroup_size(256)
fn zero(@builtin(workgroup_id) wg: vec3u, @builtin(local_invocation_index) lid: u32) {
    let c = index(wg, lid, L.more.y);
    if (c < L.fine.w) {
        x[c] = 0.0;
    }
}

fn gs(c: u32, colour: u32) {
    if (c < L.fine.w && parity(c) == colour) {
        x[c] = (b[c] + neighbours(c)) * invd[c];
    }
}

@compute @workgroup_size(256)
fn gs_red(@builtin(workgroup_id) wg: vec3u, @builtin(local_invocation_index) lid: u32) {
    gs(index(wg, lid, L.more.y), 0u);
}

@compute @workgroup_size(256)
fn gs_black(@builtin(workgroup_id) wg: vec3u, @builtin(local_invocation_index) lid: u32) {
    gs(index(wg, lid, L.more.y), 1u);
}

// r = b − (A + extra) x at coupled FLUID cells, else 0.
@compute @workgroup_size(256)
fn residual(@builtin(workgroup_id) wg: vec3u, @builtin(local_invocation_index) lid: u32) {
    let c = index(wg, lid, L.more.y);
    if (c < L.fine.w) {
        let k = code_of(c);
        let ax = (coeff[k].diag * x[c] - coeff[k].mask * neighbours(c)) + extra[c] * x[c];
        r[c] = coeff[k].coupled * (b[c] - ax);
    }
}

// bc = scale · Pᵀ r at coarse FLUID cells (the scale is in the y, z weights).
@compute @workgroup_size(256)
fn restrict_to_coarse(@builtin(workgroup_id) wg: vec3u, @builtin(local_invocation_index) lid: u32) {
    let c = index(wg, lid, L.more.z);
    if (c >= L.coarse.w) {
        return;
    }
    let cx = c % L.coarse.x;
    let cy = (c / L.coarse.x) % L.coarse.y;
    let cz = c / (L.coarse.x * L.coarse.y);
    let nx = L.fine.x;
    let ny = L.fine.y;
    var v = 0.0;
    for (var i = 0u; i < 4u; i++) {
        let px = maps[cx * 4u + i];
        var acc = 0.0;
        for (var kz = 0u; kz < 4u; kz++) {
            let pz = maps[L.maps.y + cz * 4u + kz];
            for (var ky = 0u; ky < 4u; ky++) {
                let py = maps[L.maps.x + cy * 4u + ky];
                let w = pz.y * py.y;
                if (w != 0.0) {
                    acc += w * r[(u32(pz.x) * ny + u32(py.x)) * nx + u32(px.x)];
                }
            }
        }
        v += px.y * acc;
    }
    bc[c] = select(0.0, v, coarse_code(c) != 0u);
}

// x += P xc at FLUID cells with a neighbour that is not SOLID.
@compute @workgroup_size(256)
fn prolong_add(@builtin(workgroup_id) wg: vec3u, @builtin(local_invocation_index) lid: u32) {
    let c = index(wg, lid, L.more.y);
    if (c >= L.fine.w) {
        return;
    }
    let nx = L.fine.x;
    let ny = L.fine.y;
    let fx = c % nx;
    let fy = (c / nx) % ny;
    let fz = c / (nx * ny);
    let cxn = L.coarse.x;
    let cyn = L.coarse.y;
    var v = 0.0;
    for (var i = 0u; i < 2u; i++) {
        let px = maps[L.maps.z + fx * 2u + i];
        var acc = 0.0;
        for (var kz = 0u; kz < 2u; kz++) {
            let pz = maps[L.more.x + fz * 2u + kz];
            for (var ky = 0u; ky < 2u; ky++) {
                let py = maps[L.maps.w + fy * 2u + ky];
                let w = pz.y * py.y;
                if (w != 0.0) {
                    acc += w * xc[(u32(pz.x) * cyn + u32(py.x)) * cxn + u32(px.x)];
                }
            }
        }
        v += px.y * acc;
    }
    let k = code_of(c);
    if (k != 0u && k != FLUID_BIT) {
        x[c] += v;
    }
}
