// The interval model (thesis ch. 5, render/interval.rs), appended to
// ea.wgsl: Algorithm 5.1 per pixel with the monotonic interval traversal of
// Algorithm 5.2. Rays walk the grid cell by cell (Amanatides–Woo, as
// geometry::Dda); per cell the signal is reconstructed linearly, explicitly
// from the eight corners, or — the thesis's accelerated form (Section 5.7) —
// in Newton form from three new samples that the texture unit filters; it
// is split at its extrema and each monotonic piece is composited as on the
// CPU. Blocks and cells where nothing can be visible (the CPU's Occupancy)
// are passed over.

struct Iv {
    counts: vec4u,   // intervals, reconstruction (0 none, 1 explicit, 2 cubic), skip, block shift
    table_n: vec4u,  // n, n_d, LUT entries, 0
    table: vec4f,    // lo, entries per unit, d_min, log ratio
    lut: vec4f,      // the DVR part's LUT: lo, entries per unit
    cdims: vec4u,    // cells along x, y, z; u32 words per row of cell bits
    bdims: vec4u,    // blocks along x, y, z
}

@group(1) @binding(0) var<uniform> V: Iv;
// Per interval: (lo, hi, alpha, 0) and (r, g, b, 0).
@group(1) @binding(1) var<storage, read> intervals: array<vec4f>;
@group(1) @binding(2) var<storage, read> itable: array<vec4f>;
@group(1) @binding(3) var<storage, read> lut_visible: array<u32>;
@group(1) @binding(4) var<storage, read> cell_bits: array<u32>;
@group(1) @binding(5) var<storage, read> block_dist: array<u32>;

fn iv_range(i: u32) -> vec4f {
    return intervals[2u * i];
}

fn iv_color(i: u32) -> vec3f {
    return intervals[2u * i + 1u].xyz;
}

// Lut::any_visible: whether the DVR part has σ_t > 0 in [lo, hi].
fn lut_any(lo: f32, hi: f32) -> bool {
    let n = f32(V.table_n.z);
    let i0 = u32(floor(clamp((lo - V.lut.x) * V.lut.y, 0.0, n - 1.0)));
    let i1 = min(u32(ceil(clamp((hi - V.lut.x) * V.lut.y, 0.0, n - 1.0))), V.table_n.z - 1u);
    return lut_visible[i1 + 1u] > lut_visible[i0];
}

// visible_range: the DVR part, an interval or an isosurface in [lo, hi].
fn visible(lo: f32, hi: f32) -> bool {
    if (lut_any(lo, hi)) {
        return true;
    }
    for (var i = 0u; i < V.counts.x; i++) {
        let r = iv_range(i);
        if (r.x <= hi && r.y >= lo) {
            return true;
        }
    }
    return false;
}

// Intervals::containing: the finite interval holding s (closed), or -1.
fn containing(s: f32) -> i32 {
    for (var i = 0u; i < V.counts.x; i++) {
        let r = iv_range(i);
        if (r.x < r.y && r.x <= s && s <= r.y) {
            return i32(i);
        }
    }
    return -1;
}

// IntervalTable::lookup: trilinear over (s_f, s_b, log d).
fn table_lookup(sf: f32, sb: f32, d: f32) -> vec4f {
    let n = V.table_n.x;
    let nd = V.table_n.y;
    let xf = clamp((sf - V.table.x) * V.table.y, 0.0, f32(n - 1u));
    let xb = clamp((sb - V.table.x) * V.table.y, 0.0, f32(n - 1u));
    let fi = min(u32(xf), n - 2u);
    let bi = min(u32(xb), n - 2u);
    let fw = xf - f32(fi);
    let bw = xb - f32(bi);
    let x = clamp(log(max(d, V.table.z) / V.table.z) / V.table.w * f32(nd - 1u), 0.0, f32(nd - 1u));
    let di = min(u32(x), nd - 2u);
    let dw = x - f32(di);
    let base = (fi * n + bi) * nd + di;
    var out = vec4f(0.0);
    let offs = array<u32, 4>(0u, nd, n * nd, (n + 1u) * nd);
    let wfs = array<f32, 4>(1.0 - fw, 1.0 - fw, fw, fw);
    let wbs = array<f32, 4>(1.0 - bw, bw, 1.0 - bw, bw);
    for (var q = 0u; q < 4u; q++) {
        let at = base + offs[q];
        let w = wfs[q] * wbs[q];
        out += (w * (1.0 - dw)) * itable[at];
        out += (w * dw) * itable[at + 1u];
    }
    return out;
}

// A ray's accumulation (premultiplied, front to back) and the interval
// traversal it is in (Algorithm 5.2's mono and s_thres).
struct Walk {
    rgb: vec3f,
    trans: f32,
    open: i32,     // the interval, or -1
    up: bool,
    start: f32,
    reached: f32,
}

fn add(w: ptr<function, Walk>, e: vec4f) {
    (*w).rgb += (*w).trans * e.xyz;
    (*w).trans *= 1.0 - e.w;
}

// A part inside interval i: it counts only beyond what the current
// traversal of i reached, with opacity compensated (Eq. 5.28).
fn interval_part(w: ptr<function, Walk>, i: i32, u: f32, v: f32) {
    if (u == v) {
        return;
    }
    if ((*w).open != i) {
        (*w).open = i;
        (*w).up = v > u;
        (*w).start = u;
        (*w).reached = u;
    }
    var a = min(u, (*w).reached);
    if ((*w).up) {
        a = max(u, (*w).reached);
    }
    var ahead = v < a;
    if ((*w).up) {
        ahead = v > a;
    }
    if (ahead) {
        let r = iv_range(u32(i));
        let width = r.y - r.x;
        let before = r.z * abs(a - (*w).start) / width;
        let part = r.z * abs(v - a) / width;
        var a_hat = 0.0;
        if (before < 1.0) {
            a_hat = min(part / (1.0 - before), 1.0);
        }
        add(w, vec4f(iv_color(u32(i)) * a_hat, a_hat));
        (*w).reached = v;
    }
}

// A part outside the end intervals: the DVR table between the isosurfaces
// and whole intervals it crosses, those composited in closed form.
fn free_part(w: ptr<function, Walk>, u: f32, v: f32, d: f32, t: f32, r: PixelRay, view: vec3f) {
    let lo = min(u, v);
    let hi = max(u, v);
    if (!visible(lo, hi)) {
        return;
    }
    let span = v - u;
    var s_from = u;
    var t_from = t;
    let n = V.counts.x;
    for (var k = 0u; k < n; k++) {
        var idx = n - 1u - k;
        if (v >= u) {
            idx = k;
        }
        let iv = iv_range(idx);
        var near = iv.y;
        var far = iv.x;
        if (v >= u) {
            near = iv.x;
            far = iv.y;
        }
        var inside = iv.x > lo && iv.y < hi;
        if (iv.x == iv.y) {
            inside = iv.x >= lo && iv.x < hi && iv.x != u;
        }
        if (!inside) {
            continue;
        }
        var dd = d;
        if (span != 0.0) {
            dd = d * abs((near - s_from) / span);
        }
        add(w, table_lookup(s_from, near, dd));
        let t_near = t_from + dd;
        var c = iv_color(idx) * iv.z;
        if (iv.x == iv.y && (P.region.w & SHADED) != 0u) {
            c = shade(c, iv.z, normal(r.ro + r.rd * t_near), view);
        }
        add(w, vec4f(c, iv.z));
        s_from = far;
        var dl = d;
        if (span != 0.0) {
            dl = d * abs((far - near) / span);
        }
        t_from = t_near + dl;
    }
    var dl = d;
    if (span != 0.0) {
        dl = d * abs((v - s_from) / span);
    }
    add(w, table_lookup(s_from, v, dl));
}

// One monotonic piece sa -> sb of physical length d from ray parameter t.
fn piece(w: ptr<function, Walk>, sa: f32, sb: f32, d: f32, t: f32, r: PixelRay, view: vec3f) {
    if (V.counts.x == 0u) {
        (*w).open = -1;
        if (lut_any(min(sa, sb), max(sa, sb))) {
            add(w, table_lookup(sa, sb, d));
        }
        return;
    }
    let fi = containing(sa);
    let bi = containing(sb);
    let up = sb > sa;
    // The parts (from, to, interval or -1), in traversal order (Eq. 5.25).
    var pu = array<f32, 3>(sa, sa, sa);
    var pv = array<f32, 3>(sb, sb, sb);
    var pin = array<i32, 3>(-1, -1, -1);
    var count = 1u;
    if (fi >= 0 && fi == bi) {
        pin[0] = fi;
    } else if (fi >= 0 && bi < 0) {
        let rf = iv_range(u32(fi));
        var x = rf.x;
        if (up) {
            x = rf.y;
        }
        pv[0] = x;
        pin[0] = fi;
        pu[1] = x;
        count = 2u;
    } else if (fi < 0 && bi >= 0) {
        let rb = iv_range(u32(bi));
        var x = rb.y;
        if (up) {
            x = rb.x;
        }
        pv[0] = x;
        pu[1] = x;
        pin[1] = bi;
        count = 2u;
    } else if (fi >= 0 && bi >= 0) {
        let rf = iv_range(u32(fi));
        let rb = iv_range(u32(bi));
        var x = rf.x;
        var y = rb.y;
        if (up) {
            x = rf.y;
            y = rb.x;
        }
        pv[0] = x;
        pin[0] = fi;
        pu[1] = x;
        pv[1] = y;
        pu[2] = y;
        pin[2] = bi;
        count = 3u;
    }
    let span = sb - sa;
    let stop_at = P.up.w;
    for (var q = 0u; q < count; q++) {
        if (pin[q] >= 0) {
            interval_part(w, pin[q], pu[q], pv[q]);
        } else {
            (*w).open = -1;
            var len = d;
            var start = t;
            if (span != 0.0) {
                len = d * abs((pv[q] - pu[q]) / span);
                start = t + d * abs((pu[q] - sa) / span);
            }
            free_part(w, pu[q], pv[q], len, start, r, view);
        }
        if ((*w).trans <= stop_at) {
            return;
        }
    }
}

// The cubic along the segment, monomial coefficients (interval/cubic.rs).
fn newton(s: vec4f) -> vec4f {
    let d01 = 3.0 * (s.y - s.x);
    let d12 = 3.0 * (s.z - s.y);
    let d23 = 3.0 * (s.w - s.z);
    let d012 = 1.5 * (d12 - d01);
    let d123 = 1.5 * (d23 - d12);
    let d0123 = d123 - d012;
    return vec4f(s.x, d01 - d012 / 3.0 + d0123 * (2.0 / 9.0), d012 - d0123, d0123);
}

fn explicit_cubic(v: array<f32, 8>, e: vec3f, d: vec3f) -> vec4f {
    // Along x: four edges, each linear in λ.
    var ex: array<vec2f, 4>;
    for (var q = 0u; q < 4u; q++) {
        let a = v[2u * q];
        let b = v[2u * q + 1u];
        ex[q] = vec2f(a + (b - a) * e.x, (b - a) * d.x);
    }
    // Along y: quadratic.
    let r0 = ex[1] - ex[0];
    let f0 = vec3f(ex[0].x + r0.x * e.y, ex[0].y + r0.x * d.y + r0.y * e.y, r0.y * d.y);
    let r1 = ex[3] - ex[2];
    let f1 = vec3f(ex[2].x + r1.x * e.y, ex[2].y + r1.x * d.y + r1.y * e.y, r1.y * d.y);
    // Along z: cubic.
    let r = f1 - f0;
    return vec4f(f0.x + r.x * e.z, f0.y + r.x * d.z + r.y * e.z, f0.z + r.y * d.z + r.z * e.z, r.z * d.z);
}

fn eval_cubic(c: vec4f, l: f32) -> f32 {
    return ((c.w * l + c.z) * l + c.y) * l + c.x;
}

// Cubic::pieces: [0, extrema in (0, 1) ascending, 1] and their count.
fn pieces(c: vec4f) -> vec4f {
    let a = 3.0 * c.w;
    let b = 2.0 * c.z;
    let cc = c.y;
    var out = vec4f(0.0, 1.0, 1.0, 1.0);
    var n = 0u;
    var roots = array<f32, 2>(0.0, 0.0);
    let scale = max(abs(a), max(abs(b), abs(cc)));
    if (scale == 0.0) {
        return vec4f(0.0, 1.0, 1.0, 2.0);
    }
    var r0 = -1.0;
    var r1 = -1.0;
    var two = false;
    if (abs(a) <= 1e-6 * scale) {
        if (b != 0.0) {
            r0 = -cc / b;
        }
    } else {
        let disc = b * b - 4.0 * a * cc;
        if (disc > 0.0) {
            var sgn = 1.0;
            if (b < 0.0) {
                sgn = -1.0;
            }
            let q = -0.5 * (b + sgn * sqrt(disc));
            var x0 = q / a;
            var x1 = -b / a;
            if (q != 0.0) {
                x1 = cc / q;
            }
            r0 = min(x0, x1);
            r1 = max(x0, x1);
            two = r1 != r0;
        }
    }
    if (r0 > 0.0 && r0 < 1.0) {
        roots[n] = r0;
        n++;
    }
    if (two && r1 > 0.0 && r1 < 1.0) {
        roots[n] = r1;
        n++;
    }
    if (n == 1u) {
        return vec4f(0.0, roots[0], 1.0, 3.0);
    }
    if (n == 2u) {
        // Three pieces: the bounds are 0, r0, r1, 1 (count 4).
        return vec4f(roots[0], roots[1], 1.0, 4.0);
    }
    return vec4f(0.0, 1.0, 1.0, 2.0);
}

fn corner_values(c: vec3i) -> array<f32, 8> {
    var v: array<f32, 8>;
    for (var k = 0; k < 8; k++) {
        v[k] = texel_value(textureLoad(volume, c + vec3i(k & 1, (k >> 1) & 1, k >> 2), 0).r);
    }
    return v;
}

// Whether the cell's corners' range can show anything (the CPU's
// Occupancy bit where it skips, else from the corners).
fn cell_visible(c: vec3i) -> bool {
    if (V.counts.z != 0u) {
        let cu = vec3u(c);
        let w = cell_bits[(cu.z * V.cdims.y + cu.y) * V.cdims.w + (cu.x >> 5u)];
        return ((w >> (cu.x & 31u)) & 1u) != 0u;
    }
    let v = corner_values(c);
    var lo = v[0];
    var hi = v[0];
    for (var k = 1; k < 8; k++) {
        lo = min(lo, v[k]);
        hi = max(hi, v[k]);
    }
    return visible(lo, hi);
}

fn block_distance(c: vec3i) -> u32 {
    let b = vec3u(c) >> vec3u(V.counts.w);
    let i = (b.z * V.bdims.y + b.y) * V.bdims.x + b.x;
    return (block_dist[i >> 2u] >> ((i & 3u) * 8u)) & 255u;
}

// geometry::Dda over the cells from t_start.
struct Dda {
    cell: vec3i,
    step: vec3i,
    t_max: vec3f,
    t_delta: vec3f,
    t: f32,
}

fn dda_start(r: PixelRay, t_start: f32, t_end: f32) -> Dda {
    var g: Dda;
    let hi = vec3i(V.cdims.xyz);
    let probe = t_start + min(t_end - t_start, 1e-4) * 0.5;
    for (var a = 0; a < 3; a++) {
        let p = r.ro[a] + r.rd[a] * probe;
        g.cell[a] = clamp(i32(floor(p)), 0, hi[a] - 1);
        g.step[a] = 0;
        g.t_max[a] = 3.4e38;
        g.t_delta[a] = 3.4e38;
        if (r.rd[a] > 0.0) {
            g.step[a] = 1;
            g.t_delta[a] = 1.0 / r.rd[a];
            g.t_max[a] = (f32(g.cell[a] + 1) - r.ro[a]) / r.rd[a];
        } else if (r.rd[a] < 0.0) {
            g.step[a] = -1;
            g.t_delta[a] = -1.0 / r.rd[a];
            g.t_max[a] = (f32(g.cell[a]) - r.ro[a]) / r.rd[a];
        }
    }
    g.t = t_start;
    return g;
}

@compute @workgroup_size(8, 8)
fn interval(@builtin(global_invocation_id) gid: vec3u) {
    if (!in_region(gid)) {
        return;
    }
    let r = ray_of(gid);
    if (!r.hit) {
        write_pixel(gid, vec3f(0.0), 1.0);
        return;
    }
    let view = -r.dir;
    let stop_at = P.up.w;
    let mode = V.counts.y;
    let hi = vec3i(V.cdims.xyz);
    var w: Walk;
    w.rgb = vec3f(0.0);
    w.trans = 1.0;
    w.open = -1;
    var has_carried = false;
    var carried = 0.0;
    let t_end = r.t1;
    var g = dda_start(r, r.t0, t_end);
    loop {
        if (g.t >= t_end || w.trans <= stop_at) {
            break;
        }
        let c = g.cell;
        if (any(c < vec3i(0)) || any(c >= hi)) {
            break;
        }
        // Dda::next: the axis that reaches its face first.
        let x_before_y = g.t_max.x < g.t_max.y;
        let on_x = x_before_y && g.t_max.x < g.t_max.z;
        let on_y = !x_before_y && g.t_max.y < g.t_max.z;
        var t_out = g.t_max.z;
        if (on_x) {
            t_out = g.t_max.x;
        } else if (on_y) {
            t_out = g.t_max.y;
        }
        t_out = max(min(t_out, t_end), g.t);
        let ta = g.t;
        let tb = t_out;
        g.t = t_out;
        if (on_x) {
            g.cell.x += g.step.x;
            g.t_max.x += g.t_delta.x;
        } else if (on_y) {
            g.cell.y += g.step.y;
            g.t_max.y += g.t_delta.y;
        } else {
            g.cell.z += g.step.z;
            g.t_max.z += g.t_delta.z;
        }
        if (V.counts.z != 0u) {
            let dist = block_distance(c);
            if (dist > 0u) {
                has_carried = false;
                w.open = -1;
                if (dist > 1u) {
                    // Every block within L∞ distance dist - 1 is empty: go
                    // on from where the ray leaves that cube of blocks.
                    let b = vec3i(vec3u(c) >> vec3u(V.counts.w));
                    let t_exit = cube_exit(r, b, i32(dist), f32(1u << V.counts.w));
                    if (t_exit > g.t && t_exit < t_end) {
                        g = dda_start(r, t_exit, t_end);
                    } else if (t_exit >= t_end) {
                        break;
                    }
                }
                continue;
            }
        }
        if (tb <= ta) {
            continue;
        }
        if (!cell_visible(c)) {
            has_carried = false;
            w.open = -1;
            continue;
        }
        let len = tb - ta;
        let cf = vec3f(c);
        let e = clamp(r.ro + r.rd * ta - cf, vec3f(0.0), vec3f(1.0));
        let xb = clamp(r.ro + r.rd * tb - cf, vec3f(0.0), vec3f(1.0));
        let d = xb - e;
        var cubic: vec4f;
        if (mode == 1u) {
            cubic = explicit_cubic(corner_values(c), e, d);
        } else if (mode == 2u) {
            // Section 5.7: three new samples from the texture unit.
            var s0 = carried;
            if (!has_carried) {
                s0 = value(cf + e);
            }
            cubic = newton(vec4f(s0, value(cf + e + d * (1.0 / 3.0)),
                                 value(cf + e + d * (2.0 / 3.0)), value(cf + xb)));
        } else {
            var s0 = carried;
            if (!has_carried) {
                s0 = value(cf + e);
            }
            let s3 = value(cf + xb);
            cubic = vec4f(s0, s3 - s0, 0.0, 0.0);
        }
        // The bounds [0, b1, b2, 1] of the pieces: linear has one piece.
        var bounds = array<f32, 4>(0.0, 1.0, 1.0, 1.0);
        var count = 2u;
        if (mode != 0u) {
            let pc = pieces(cubic);
            count = u32(pc.w);
            if (count == 3u) {
                bounds = array<f32, 4>(0.0, pc.y, 1.0, 1.0);
            } else if (count == 4u) {
                bounds = array<f32, 4>(0.0, pc.x, pc.y, 1.0);
            }
        }
        var sa = eval_cubic(cubic, 0.0);
        for (var q = 0u; q + 1u < count; q++) {
            let la = bounds[q];
            let lb = bounds[q + 1u];
            let sb = eval_cubic(cubic, lb);
            piece(&w, sa, sb, len * (lb - la), ta + len * la, r, view);
            sa = sb;
        }
        carried = sa;
        has_carried = true;
    }
    write_pixel(gid, w.rgb, w.trans);
}
