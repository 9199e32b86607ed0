//! The vector work of one FISTA iteration (Algorithm 7.1), fused: each
//! kernel is one parallel pass over the volume or the images, where NumPy
//! would make several and allocate temporaries.

use rayon::prelude::*;

/// Elements per task.
const CHUNK: usize = 1 << 16;

/// The ℓ1 weight: one for all voxels, or one per voxel.
#[derive(Debug, Clone, Copy)]
pub enum Gamma<'a> {
    Scalar(f32),
    Map(&'a [f32]),
}

/// The proximal gradient step in place: `grad ← max(y − step·grad − scale·γ, 0)`.
pub fn prox_step(grad: &mut [f32], y: &[f32], gamma: Gamma<'_>, step: f32, scale: f32) {
    assert_eq!(grad.len(), y.len());
    grad.par_chunks_mut(CHUNK)
        .zip(y.par_chunks(CHUNK))
        .enumerate()
        .for_each(|(c, (g, y))| match gamma {
            Gamma::Scalar(w) => {
                for (g, &y) in g.iter_mut().zip(y) {
                    *g = (y - step * *g - scale * w).max(0.0);
                }
            }
            Gamma::Map(m) => {
                let m = &m[c * CHUNK..][..g.len()];
                for ((g, &y), &w) in g.iter_mut().zip(y).zip(m) {
                    *g = (y - step * *g - scale * w).max(0.0);
                }
            }
        });
}

/// The momentum step in place, `y ← new + β (new − old)`; returns
/// `(Σ (new − old)², Σ new²)` for the relative change.
pub fn momentum(y: &mut [f32], new: &[f32], old: &[f32], beta: f32) -> (f64, f64) {
    assert!(y.len() == new.len() && new.len() == old.len());
    y.par_chunks_mut(CHUNK)
        .zip(new.par_chunks(CHUNK).zip(old.par_chunks(CHUNK)))
        .map(|(y, (n, o))| {
            let (mut dd, mut nn) = (0.0f64, 0.0f64);
            for ((y, &n), &o) in y.iter_mut().zip(n).zip(o) {
                let d = n - o;
                *y = n + beta * d;
                dd += (d * d) as f64;
                nn += (n * n) as f64;
            }
            (dd, nn)
        })
        .reduce(|| (0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1))
}

/// `Σ (a − b)²` over each consecutive block of `block` values (per view).
pub fn squared_distances(a: &[f32], b: &[f32], block: usize) -> Vec<f64> {
    assert!(a.len() == b.len() && block > 0 && a.len().is_multiple_of(block));
    a.par_chunks(block)
        .zip(b.par_chunks(block))
        .map(|(a, b)| {
            a.chunks(CHUNK)
                .zip(b.chunks(CHUNK))
                .map(|(a, b)| {
                    a.iter()
                        .zip(b)
                        .map(|(&x, &y)| ((x - y) * (x - y)) as f64)
                        .sum::<f64>()
                })
                .sum()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fused_steps_match_their_definitions() {
        let n = 3 * CHUNK + 17;
        let y: Vec<f32> = (0..n)
            .map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 0.5)
            .collect();
        let grad0: Vec<f32> = (0..n)
            .map(|i| ((i * 104729) % 1000) as f32 / 1000.0)
            .collect();
        let map: Vec<f32> = (0..n).map(|i| (i % 5) as f32 * 0.01).collect();
        let mut g = grad0.clone();
        prox_step(&mut g, &y, Gamma::Map(&map), 0.5, 2.0);
        for i in 0..n {
            assert_eq!(g[i], (y[i] - 0.5 * grad0[i] - 2.0 * map[i]).max(0.0));
        }
        let mut yy = y.clone();
        let (dd, nn) = momentum(&mut yy, &g, &y, 0.3);
        let want_dd: f64 = g
            .iter()
            .zip(&y)
            .map(|(a, b)| ((a - b) * (a - b)) as f64)
            .sum();
        assert!((dd - want_dd).abs() < 1e-9 * want_dd.max(1.0));
        assert!((nn - g.iter().map(|a| (a * a) as f64).sum::<f64>()).abs() < 1e-6);
        assert_eq!(yy[5], g[5] + 0.3 * (g[5] - y[5]));
        let per = squared_distances(&g, &y, n);
        assert!((per[0] - want_dd).abs() < 1e-9 * want_dd.max(1.0));
    }
}
