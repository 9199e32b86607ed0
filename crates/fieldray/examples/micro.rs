use fieldray::geometry::V3;
use fieldray::grid::Grid;
use std::time::Instant;
fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse().unwrap())
        .unwrap_or(256);
    let data: Vec<f32> = (0..n * n * n)
        .map(|i| ((i * 7919) % 1000) as f32 / 1000.0)
        .collect();
    let g = Grid::new(&data, [n, n, n], [1.0; 3], [0.0; 3]).unwrap();
    let m = 33_000_000usize;
    // along x rays: 512 samples per ray
    let t = Instant::now();
    let mut acc = 0.0f32;
    let mut cnt = 0usize;
    'outer: for j in 0..n {
        for k in 0..n {
            for s in 0..(2 * n - 2) {
                let p = V3::new(s as f32 * 0.5 * 0.998, j as f32 + 0.3, k as f32 + 0.7);
                acc += g.trilinear(p);
                cnt += 1;
                if cnt >= m {
                    break 'outer;
                }
            }
        }
    }
    let el = t.elapsed().as_secs_f64();
    eprintln!(
        "scalar trilinear: {:.2} ns/sample ({acc})",
        el * 1e9 / cnt as f64
    );
    let t = Instant::now();
    let mut acc4 = [0.0f32; 4];
    let mut cnt = 0usize;
    'outer2: for j in 0..n {
        for k in 0..n {
            for s in (0..(2 * n - 4)).step_by(4) {
                let px = [0, 1, 2, 3].map(|l| (s + l) as f32 * 0.5 * 0.998);
                let r = g.trilinear4(px, [j as f32 + 0.3; 4], [k as f32 + 0.7; 4]);
                for l in 0..4 {
                    acc4[l] += r[l];
                }
                cnt += 4;
                if cnt >= m {
                    break 'outer2;
                }
            }
        }
    }
    let el = t.elapsed().as_secs_f64();
    eprintln!(
        "trilinear4: {:.2} ns/sample ({acc4:?})",
        el * 1e9 / cnt as f64
    );
    let t = Instant::now();
    let mut acc4 = [0.0f32; 4];
    let mut cnt = 0usize;
    'outer3: for j in 0..n {
        for k in 0..n {
            for s in (0..(2 * n - 4)).step_by(4) {
                let px = [0, 1, 2, 3].map(|l| (s + l) as f32 * 0.5 * 0.998);
                let r = tri_fast(
                    &data,
                    [n, n, n],
                    px,
                    [j as f32 + 0.3; 4],
                    [k as f32 + 0.7; 4],
                );
                for l in 0..4 {
                    acc4[l] += r[l];
                }
                cnt += 4;
                if cnt >= m {
                    break 'outer3;
                }
            }
        }
    }
    let el = t.elapsed().as_secs_f64();
    eprintln!(
        "tri_fast: {:.2} ns/sample ({acc4:?})",
        el * 1e9 / cnt as f64
    );
}

#[allow(dead_code)]
#[inline(always)]
pub fn tri_fast(
    data: &[f32],
    dims: [usize; 3],
    ux: [f32; 4],
    uy: [f32; 4],
    uz: [f32; 4],
) -> [f32; 4] {
    let [nx, ny, nz] = dims;
    let (sy, sz) = (nx, nx * ny);
    let mut base = [0usize; 4];
    let (mut ax, mut ay, mut az) = ([0.0f32; 4], [0.0f32; 4], [0.0f32; 4]);
    let lim = [(nx - 1) as f32, (ny - 1) as f32, (nz - 1) as f32];
    let (mx, my, mz) = ((nx - 2) as i32, (ny - 2) as i32, (nz - 2) as i32);
    let mut ii = [[0i32; 4]; 3];
    for l in 0..4 {
        let fx = ux[l].max(0.0).min(lim[0]);
        let fy = uy[l].max(0.0).min(lim[1]);
        let fz = uz[l].max(0.0).min(lim[2]);
        let i = unsafe { fx.to_int_unchecked::<i32>() }.min(mx);
        let j = unsafe { fy.to_int_unchecked::<i32>() }.min(my);
        let k = unsafe { fz.to_int_unchecked::<i32>() }.min(mz);
        ax[l] = fx - i as f32;
        ay[l] = fy - j as f32;
        az[l] = fz - k as f32;
        ii[0][l] = i;
        ii[1][l] = j;
        ii[2][l] = k;
    }
    for l in 0..4 {
        base[l] = ii[2][l] as usize * sz + ii[1][l] as usize * sy + ii[0][l] as usize;
    }
    let mut c = [[0.0f32; 4]; 8];
    for l in 0..4 {
        let b = base[l];
        let at = |o: usize| unsafe { *data.get_unchecked(b + o) };
        c[0][l] = at(0);
        c[1][l] = at(1);
        c[2][l] = at(sy);
        c[3][l] = at(sy + 1);
        c[4][l] = at(sz);
        c[5][l] = at(sz + 1);
        c[6][l] = at(sz + sy);
        c[7][l] = at(sz + sy + 1);
    }
    let mut out = [0.0f32; 4];
    for l in 0..4 {
        let c00 = c[0][l] + ax[l] * (c[1][l] - c[0][l]);
        let c10 = c[2][l] + ax[l] * (c[3][l] - c[2][l]);
        let c01 = c[4][l] + ax[l] * (c[5][l] - c[4][l]);
        let c11 = c[6][l] + ax[l] * (c[7][l] - c[6][l]);
        let c0 = c00 + ay[l] * (c10 - c00);
        let c1 = c01 + ay[l] * (c11 - c01);
        out[l] = c0 + az[l] * (c1 - c0);
    }
    out
}
