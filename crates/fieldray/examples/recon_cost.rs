//! The cost of the per-cell reconstruction alone (thesis ch. 5.4, Table 5.1's
//! "explicit" vs "accelerated"), on this CPU: the Newton form from three new
//! trilinear samples (the front one carried from the previous cell) against
//! the explicit expansion of the eight corners after Marchesin and de
//! Verdière. Both start from the eight corners already loaded, as the
//! interval renderer does.
//!
//!     cargo run --release -p fieldray --example recon_cost
//!
//! Results are in benchmarks/RESULTS.md (interval volumes).

#![allow(clippy::print_stdout)] // a benchmark reports on stdout

use fieldray::interval::cubic::Cubic;
use fieldray::interval::trilinear;
use std::hint::black_box;
use std::time::Instant;

/// Cells: corners, entry point, and exit − entry (bottom face to top face).
type Cell = ([f32; 8], [f32; 3], [f32; 3]);

/// Mean nanoseconds per cell of `f` over `reps` passes of `cells`.
fn time(cells: &[Cell], reps: usize, mut f: impl FnMut(&Cell) -> f32) -> f64 {
    let t = Instant::now();
    let mut acc = 0.0f32;
    for c in cells.iter().cycle().take(cells.len() * reps) {
        acc += f(c);
    }
    black_box(acc);
    t.elapsed().as_secs_f64() / (cells.len() * reps) as f64 * 1e9
}

fn main() {
    // Few enough cells to stay in cache: the renderer has the corners in
    // registers when it reconstructs.
    let (n, reps) = (16_384, 200);
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut uniform = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    let cells: Vec<Cell> = (0..n)
        .map(|_| {
            let v = std::array::from_fn(|_| uniform());
            let e = [uniform(), uniform(), 0.0];
            let x = [uniform(), uniform(), 1.0];
            (v, e, [x[0] - e[0], x[1] - e[1], x[2] - e[2]])
        })
        .collect();
    let mut ratios = Vec::new();
    for round in 1..=7 {
        let mut carried = 0.0f32;
        let newton = time(&cells, reps, |(v, e, d)| {
            let s = |l: f32| trilinear(v, [0, 1, 2].map(|a| e[a] + d[a] * l));
            let back = s(1.0);
            let c = Cubic::newton([carried, s(1.0 / 3.0), s(2.0 / 3.0), back]);
            carried = back;
            c.c[1] + c.c[2] + c.c[3]
        });
        let explicit = time(&cells, reps, |(v, e, d)| {
            let c = Cubic::explicit(black_box(*v), *e, *d);
            c.c[1] + c.c[2] + c.c[3]
        });
        println!(
            "round {round}: newton {newton:.1} ns/cell, explicit {explicit:.1} ns/cell, \
             newton is {:.2}x as fast as explicit",
            explicit / newton
        );
        ratios.push(explicit / newton);
    }
    ratios.sort_by(f64::total_cmp);
    println!(
        "median: newton is {:.2}x as fast as explicit",
        ratios[ratios.len() / 2]
    );
}
