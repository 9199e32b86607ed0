//! Core-level checks of the Poisson kernels: the matrix-free operator is
//! symmetric, every preconditioner is symmetric, PCG solves a manufactured
//! problem, and thread counts do not change results.

use fieldray::cancel::Cancel;
use fieldray::poisson::{
    kernels, solve, BlockSsor, Domain, Identity, IncompletePoisson, Jacobi, Multigrid, Outside,
    Preconditioner, SolveOptions, Ssor, AIR, FLUID, SOLID,
};
use fieldray::rng::uniform;

fn domain(dims: [usize; 3], planar: bool, outside: Outside, seed: u64) -> Domain {
    let n = dims.iter().product::<usize>();
    let types: Vec<i8> = (0..n)
        .map(|i| {
            let u = uniform(seed, i as u64);
            if i == 0 || u < 0.8 {
                FLUID
            } else if u < 0.95 {
                SOLID
            } else {
                AIR
            }
        })
        .collect();
    Domain::new(&types, dims, planar, [1.0, 0.7, 1.3], outside).unwrap()
}

fn unit(n: usize, i: usize) -> Vec<f64> {
    let mut v = vec![0.0; n];
    v[i] = 1.0;
    v
}

/// `e_jᵀ M e_i == e_iᵀ M e_j` for pairs of FLUID cells.
fn check_symmetric(dom: &Domain, apply: &dyn Fn(&[f64], &mut [f64])) {
    let n = dom.len();
    let fluid: Vec<usize> = (0..n).filter(|&i| dom.types()[i] == FLUID).collect();
    let mut mu = vec![0.0; n];
    let mut mv = vec![0.0; n];
    for (k, &i) in fluid.iter().enumerate().step_by(7) {
        let j = fluid[(k * 13 + 5) % fluid.len()];
        apply(&unit(n, i), &mut mu);
        apply(&unit(n, j), &mut mv);
        assert!(
            (mu[j] - mv[i]).abs() <= 1e-12 * (1.0 + mu[j].abs()),
            "{i} {j}"
        );
    }
}

fn all_preconditioners(dom: &Domain) -> Vec<Box<dyn Preconditioner<f64>>> {
    vec![
        Box::new(Identity),
        Box::new(Jacobi),
        Box::new(IncompletePoisson),
        Box::new(Ssor::new(1.3).unwrap()),
        Box::new(BlockSsor::new(1.0, 16).unwrap()),
        Box::new(Multigrid::<f64>::new(dom, 2).unwrap()),
    ]
}

#[test]
fn operator_and_preconditioners_are_symmetric() {
    for (dims, planar, outside) in [
        ([9, 8, 1], true, Outside::Air),
        ([7, 6, 5], false, Outside::Solid),
        ([18, 17, 9], false, Outside::Air),
    ] {
        let dom = domain(dims, planar, outside, 3);
        check_symmetric(&dom, &|v, out| kernels::apply(&dom, v, out));
        for pc in &all_preconditioners(&dom) {
            check_symmetric(&dom, &|v, out| pc.apply(&dom, v, out));
        }
    }
}

#[test]
fn pcg_solves_a_manufactured_problem_with_every_preconditioner() {
    let dom = domain([20, 18, 16], false, Outside::Air, 9);
    assert_eq!(dom.n_floating(), 0);
    let n = dom.len();
    let exact: Vec<f64> = (0..n)
        .map(|i| match dom.types()[i] {
            FLUID => uniform(1, i as u64) as f64 - 0.5,
            _ => 0.0,
        })
        .collect();
    let mut b = vec![0.0; n];
    kernels::apply(&dom, &exact, &mut b);
    let opts = SolveOptions {
        rtol: 1e-11,
        ..SolveOptions::default()
    };
    for pc in &all_preconditioners(&dom) {
        let mut go = |_, _| true;
        let (x, info) =
            solve::<f64>(&dom, &b, None, pc.as_ref(), &opts, &mut go, &Cancel::new()).unwrap();
        assert!(info.reason.converged(), "{}: {:?}", pc.name(), info.reason);
        let err = x
            .iter()
            .zip(&exact)
            .map(|(a, e)| (a - e).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-7, "{}: max error {err}", pc.name());
    }
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let dom = domain([24, 20, 18], false, Outside::Air, 5);
    let b: Vec<f64> = (0..dom.len())
        .map(|i| uniform(2, i as u64) as f64)
        .collect();
    let run = |threads| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mg = Multigrid::<f64>::new(&dom, 2).unwrap();
            let mut go = |_, _| true;
            let opts = SolveOptions::default();
            solve::<f64>(&dom, &b, None, &mg, &opts, &mut go, &Cancel::new())
                .unwrap()
                .0
        })
    };
    assert_eq!(run(1), run(3));
}

#[test]
fn bad_domains_are_errors() {
    let one = [1.0; 3];
    // The argument named, and a piece of the message telling which check refused it.
    let refused = |types: &[i8], planar: bool, spacing: [f64; 3], arg, expected| {
        let e = Domain::new(types, [2, 2, 2], planar, spacing, Outside::Air).unwrap_err();
        assert_eq!(e.arg(), Some(arg), "{e}");
        assert!(e.to_string().contains(expected), "{e}");
    };
    refused(&[SOLID; 8], false, one, "cell_types", "at least one FLUID");
    refused(&[AIR; 8], false, one, "cell_types", "at least one FLUID");
    refused(&[FLUID; 8], false, [1.0, 0.0, 1.0], "spacing", "along y");
    refused(
        &[FLUID; 8],
        false,
        [1.0, 1.0, f64::NAN],
        "spacing",
        "along z",
    );
    refused(&[5; 8], false, one, "cell_types", "the value 5");
    refused(&[-1; 8], false, one, "cell_types", "the value -1");
    refused(&[FLUID; 7], false, one, "cell_types", "8 cells");
    refused(&[FLUID; 8], true, one, "cell_types", "nz == 1");
    assert!(Domain::new(&[FLUID; 8], [2, 2, 2], false, one, Outside::Air).is_ok());
}

#[test]
fn large_planes_are_swept_in_blocks_with_the_same_results() {
    // nx * ny above the blocking threshold: the kernels walk y-blocks along z.
    let dom = domain([160, 110, 5], false, Outside::Air, 11);
    let n = dom.len();
    let exact: Vec<f64> = (0..n)
        .map(|i| match dom.types()[i] {
            FLUID => uniform(3, i as u64) as f64 - 0.5,
            _ => 0.0,
        })
        .collect();
    let mut b = vec![0.0; n];
    kernels::apply(&dom, &exact, &mut b);
    // The blocked operator equals a row-range application row by row.
    let mut by_rows = vec![0.0; n];
    for row in 0..110 * 5 {
        kernels::apply_rows(&dom, row..row + 1, &exact, &mut by_rows);
    }
    assert_eq!(b, by_rows);
    let opts = SolveOptions {
        rtol: 1e-10,
        ..SolveOptions::default()
    };
    let run = |threads: usize, pc: &dyn Preconditioner<f64>| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut go = |_, _| true;
            solve::<f64>(&dom, &b, None, pc, &opts, &mut go, &Cancel::new()).unwrap()
        })
    };
    let mg = Multigrid::<f64>::new(&dom, 2).unwrap();
    for pc in [&IncompletePoisson as &dyn Preconditioner<f64>, &mg] {
        let (x1, info) = run(1, pc);
        assert!(info.reason.converged());
        let err = x1
            .iter()
            .zip(&exact)
            .map(|(a, e)| (a - e).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-6, "{}: {err}", pc.name());
        assert_eq!(x1, run(3, pc).0);
    }
}
