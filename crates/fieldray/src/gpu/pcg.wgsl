// The PCG passes of Algorithm 8.1 (thesis ch. 8) in float32, one thread per
// cell: the matrix-free 7-point operator and the stencil preconditioners
// of poisson/kernels.rs (same coefficients, indexed by the cell's code),
// each pass reducing its dot products per workgroup in workgroup memory.
// Vectors hold zero at every non-FLUID cell, as on the CPU.
//
// The scalars (ρ, σ, α, β) stay on the device: one-workgroup `finish_*`
// passes add the workgroups' sums and take the solver's decisions
// (breakdown, the recursive residual under the tolerance, the iteration
// limit), after which every pass leaves the vectors alone. So the host
// records several iterations per submission and reads back only the
// scalars and the residual history.

struct Params {
    dims: vec4u,      // nx, ny, nz, cells
    groups: vec4u,    // workgroups along x, preconditioner (0 none, 1 jacobi, 2 ip, 3 multigrid: dot_rh after the V-cycle), workgroups
    a: vec4f,         // 1/h² along x, y, z
    control: vec4f,   // tolerance on ‖r‖
    limits: vec4u,    // maximum iterations
}

const RUNNING: u32 = 0u;
const SMALL_RESIDUAL: u32 = 1u;
const BREAKDOWN: u32 = 2u;
const LIMIT: u32 = 3u;
const HISTORY: u32 = 64u;

struct Scalars {
    rho: f32,
    sigma: f32,
    alpha: f32,
    beta: f32,
    iteration: u32,
    state: u32,
    pad0: u32,
    pad1: u32,
}

// Per code: diagonal, 1/diagonal (FLUID), FLUID mask.
struct Coeff {
    diag: f32,
    inv: f32,
    mask: f32,
    pad: f32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> codes: array<u32>;
@group(0) @binding(2) var<storage, read> coeff: array<Coeff, 256>;
@group(0) @binding(3) var<storage, read_write> x: array<f32>;
@group(0) @binding(4) var<storage, read_write> r: array<f32>;
@group(0) @binding(5) var<storage, read_write> h: array<f32>;
@group(0) @binding(6) var<storage, read_write> d: array<f32>;
@group(0) @binding(7) var<storage, read_write> t: array<f32>;
// Per pass that reduces (matvec, update, precondition): one sum per workgroup.
@group(0) @binding(8) var<storage, read_write> partial: array<f32>;
@group(0) @binding(9) var<storage, read_write> S: Scalars;
// ‖r‖² after iteration k at k % HISTORY.
@group(0) @binding(10) var<storage, read_write> history: array<f32>;

const WG: u32 = 256u;
var<workgroup> sums: array<f32, 256>;

fn code(c: u32) -> u32 {
    return (codes[c >> 2u] >> ((c & 3u) * 8u)) & 255u;
}

fn cell(wg: vec3u, lid: u32) -> u32 {
    return (wg.y * P.groups.x + wg.x) * WG + lid;
}

// Sum v over the workgroup; thread 0 stores it in the pass's slot for the
// finish_* passes, which add the workgroups' sums on the device.
fn reduce(wg: vec3u, lid: u32, v: f32, slot: u32) {
    sums[lid] = v;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s >>= 1u) {
        if (lid < s) {
            sums[lid] += sums[lid + s];
        }
        workgroupBarrier();
    }
    if (lid == 0u) {
        partial[slot * P.groups.z + wg.y * P.groups.x + wg.x] = sums[0];
    }
}

// Neighbour weights of cell c: -x, +x, -y, +y, -z, +z (zero beyond the grid).
struct Geo {
    c: u32,
    sy: u32,
    sz: u32,
    wxm: f32,
    wxp: f32,
    wym: f32,
    wyp: f32,
    wzm: f32,
    wzp: f32,
}

fn geo(c: u32) -> Geo {
    let nx = P.dims.x;
    let ny = P.dims.y;
    let ix = c % nx;
    let iy = (c / nx) % ny;
    let iz = c / (nx * ny);
    var g: Geo;
    g.c = c;
    g.sy = nx;
    g.sz = nx * ny;
    g.wxm = select(0.0, P.a.x, ix > 0u);
    g.wxp = select(0.0, P.a.x, ix + 1u < nx);
    g.wym = select(0.0, P.a.y, iy > 0u);
    g.wyp = select(0.0, P.a.y, iy + 1u < ny);
    g.wzm = select(0.0, P.a.z, iz > 0u);
    g.wzp = select(0.0, P.a.z, iz + 1u < P.dims.z);
    return g;
}

// v at c + offset, or 0 where the weight says the neighbour does not exist.
fn at_d(c: u32, off: i32, w: f32) -> f32 {
    if (w == 0.0) { return 0.0; }
    return d[u32(i32(c) + off)];
}
fn at_r(c: u32, off: i32, w: f32) -> f32 {
    if (w == 0.0) { return 0.0; }
    return r[u32(i32(c) + off)];
}
fn code_at(c: u32, off: i32, w: f32) -> u32 {
    if (w == 0.0) { return 0u; }
    return code(u32(i32(c) + off));
}

// d = h + beta d.
@compute @workgroup_size(256)
fn direction(@builtin(workgroup_id) wg: vec3u, @builtin(local_invocation_index) lid: u32) {
    let c = cell(wg, lid);
    if (c < P.dims.w && S.state == RUNNING) {
        d[c] = h[c] + S.beta * d[c];
    }
}

// t = A d; partial sums of d·t.
@compute @workgroup_size(256)
fn matvec(@builtin(workgroup_id) wg: vec3u, @builtin(local_invocation_index) lid: u32) {
    let c = cell(wg, lid);
    var dt = 0.0;
    if (c < P.dims.w && S.state == RUNNING) {
        let g = geo(c);
        let k = code(c);
        let sy = i32(g.sy);
        let sz = i32(g.sz);
        let s = g.wxm * at_d(c, -1, g.wxm) + g.wxp * at_d(c, 1, g.wxp)
            + g.wym * at_d(c, -sy, g.wym) + g.wyp * at_d(c, sy, g.wyp)
            + g.wzm * at_d(c, -sz, g.wzm) + g.wzp * at_d(c, sz, g.wzp);
        let tc = coeff[k].diag * d[c] - coeff[k].mask * s;
        t[c] = tc;
        dt = d[c] * tc;
    }
    reduce(wg, lid, dt, 0u);
}

// x += alpha d; r -= alpha t; partial sums of r·r.
@compute @workgroup_size(256)
fn update(@builtin(workgroup_id) wg: vec3u, @builtin(local_invocation_index) lid: u32) {
    let c = cell(wg, lid);
    var rr = 0.0;
    if (c < P.dims.w && S.state == RUNNING) {
        let alpha = S.alpha;
        x[c] += alpha * d[c];
        let rc = r[c] - alpha * t[c];
        r[c] = rc;
        rr = rc * rc;
    }
    reduce(wg, lid, rr, 1u);
}

// h = M⁻¹ r (none, Jacobi, incomplete Poisson: poisson::kernels::ip_at);
// partial sums of r·h.
@compute @workgroup_size(256)
fn precondition(@builtin(workgroup_id) wg: vec3u, @builtin(local_invocation_index) lid: u32) {
    let c = cell(wg, lid);
    var rh = 0.0;
    if (c < P.dims.w && S.state == RUNNING) {
        let k = code(c);
        var hc: f32;
        switch P.groups.y {
            case 0u: { hc = coeff[k].mask * r[c]; }
            case 1u: { hc = coeff[k].inv * r[c]; }
            default: {
                let g = geo(c);
                let sy = i32(g.sy);
                let sz = i32(g.sz);
                let mx = g.wxm * coeff[code_at(c, -1, g.wxm)].inv;
                let my = g.wym * coeff[code_at(c, -sy, g.wym)].inv;
                let mz = g.wzm * coeff[code_at(c, -sz, g.wzm)].inv;
                let mii = 1.0 + mx * mx + my * my + mz * mz;
                let up = g.wxp * at_r(c, 1, g.wxp) + g.wyp * at_r(c, sy, g.wyp)
                    + g.wzp * at_r(c, sz, g.wzp);
                let lo = mx * at_r(c, -1, g.wxm) + my * at_r(c, -sy, g.wym)
                    + mz * at_r(c, -sz, g.wzm);
                hc = coeff[k].mask * (mii * r[c] + lo + coeff[k].inv * up);
            }
        }
        h[c] = hc;
        rh = r[c] * hc;
    }
    reduce(wg, lid, rh, 2u);
}

// Partial sums of r·h (after a preconditioner that is not a stencil: the
// multigrid V-cycle).
@compute @workgroup_size(256)
fn dot_rh(@builtin(workgroup_id) wg: vec3u, @builtin(local_invocation_index) lid: u32) {
    let c = cell(wg, lid);
    var rh = 0.0;
    if (c < P.dims.w && S.state == RUNNING) {
        rh = r[c] * h[c];
    }
    reduce(wg, lid, rh, 2u);
}

// The sum of a pass's workgroup sums (one workgroup adds them all).
fn total(slot: u32, lid: u32) -> f32 {
    var s = 0.0;
    for (var i = lid; i < P.groups.z; i += WG) {
        s += partial[slot * P.groups.z + i];
    }
    sums[lid] = s;
    workgroupBarrier();
    for (var k = WG / 2u; k > 0u; k >>= 1u) {
        if (lid < k) {
            sums[lid] += sums[lid + k];
        }
        workgroupBarrier();
    }
    return sums[0];
}

// (By the bits: WGSL does not promise IEEE comparisons with NaN or inf.)
fn finite(v: f32) -> bool {
    return (bitcast<u32>(v) & 0x7f800000u) != 0x7f800000u;
}

// ρ = r·h of a fresh start (β = 0: the first direction is h).
@compute @workgroup_size(256)
fn finish_rho(@builtin(local_invocation_index) lid: u32) {
    let rh = total(2u, lid);
    if (lid == 0u && S.state == RUNNING) {
        S.rho = rh;
        S.beta = 0.0;
    }
}

// σ = d·A d; α = ρ / σ, or a breakdown.
@compute @workgroup_size(256)
fn finish_sigma(@builtin(local_invocation_index) lid: u32) {
    let sigma = total(0u, lid);
    if (lid == 0u && S.state == RUNNING) {
        S.sigma = sigma;
        if (!(finite(sigma) && finite(S.rho) && sigma > 0.0)) {
            S.state = BREAKDOWN;
        } else {
            S.alpha = S.rho / sigma;
        }
    }
}

// One iteration done: record ‖r‖², stop where it meets the tolerance (the
// host then checks the true residual) or at the limit, else β = ρ'/ρ.
@compute @workgroup_size(256)
fn finish_update(@builtin(local_invocation_index) lid: u32) {
    let rr = total(1u, lid);
    let rho_new = total(2u, lid);
    if (lid == 0u && S.state == RUNNING) {
        S.iteration += 1u;
        history[S.iteration % HISTORY] = rr;
        if (sqrt(rr) <= P.control.x) {
            S.state = SMALL_RESIDUAL;
        } else {
            S.beta = rho_new / S.rho;
            S.rho = rho_new;
            if (S.iteration >= P.limits.x) {
                S.state = LIMIT;
            }
        }
    }
}
