//! Elimination against dense oracles: least squares, equality-constrained least squares (KKT),
//! Schur complements, marginal covariances; and every rank-deficiency / bad-input error.
#![allow(clippy::unwrap_used, missing_docs)]

use factorgraph::linear::JacobianFactor;
use factorgraph::{
    EliminationPlan, FactorGraphError, GaussianFactorGraph, Key, Ordering, VectorValues, eliminate_partial,
    eliminate_sequential, marginal_covariance,
};
use faer::prelude::*;
use faer::{Mat, MatRef};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn k(i: usize) -> Key {
    Key::symbol('v', i as u64)
}

fn random_mat(rng: &mut ChaCha8Rng, r: usize, c: usize) -> Mat<f64> {
    Mat::from_fn(r, c, |_, _| rng.random_range(-1.0..1.0))
}

/// A random sparse system: `n` variables of dimension 1-3, a unary factor on each (so that `A`
/// has full column rank) and `extra` factors over 2-3 random variables.
fn random_soft_graph(seed: u64, n: usize, extra: usize) -> (GaussianFactorGraph, Vec<usize>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let dims: Vec<usize> = (0..n).map(|_| rng.random_range(1..=3)).collect();
    let mut g = GaussianFactorGraph::new();
    for i in 0..n {
        let rows = dims[i] + rng.random_range(0..2);
        let b = (0..rows).map(|_| rng.random_range(-1.0..1.0)).collect();
        g.add(JacobianFactor::new(vec![(k(i), random_mat(&mut rng, rows, dims[i]))], b, vec![]).unwrap());
    }
    for _ in 0..extra {
        let arity = rng.random_range(2..=3).min(n);
        let mut ks: Vec<usize> = Vec::new();
        while ks.len() < arity {
            let c = rng.random_range(0..n);
            if !ks.contains(&c) {
                ks.push(c);
            }
        }
        let rows = rng.random_range(1..=4);
        let blocks = ks.iter().map(|&i| (k(i), random_mat(&mut rng, rows, dims[i]))).collect();
        let b = (0..rows).map(|_| rng.random_range(-1.0..1.0)).collect();
        g.add(JacobianFactor::new(blocks, b, vec![]).unwrap());
    }
    (g, dims)
}

fn order_of(n: usize) -> Vec<Key> {
    (0..n).map(k).collect()
}

fn flatten(x: &VectorValues, order: &[Key]) -> Vec<f64> {
    order.iter().flat_map(|key| x.get(*key).unwrap().to_vec()).collect()
}

fn dense_lstsq(a: MatRef<'_, f64>, b: &[f64]) -> Vec<f64> {
    let bc = Col::from_fn(b.len(), |i| b[i]);
    let x: Col<f64> = a.qr().solve_lstsq(&bc);
    x.iter().copied().collect()
}

fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let num = a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    let den = b.iter().fold(0.0f64, |m, y| m.max(y.abs())).max(1.0);
    num / den
}

/// Hard rows: elimination with constrained rows equals the dense KKT solution of
/// `min ‖A x − b‖² s.t. C x = d`, and the hard rows hold to 1e-12.
fn check_direct_elimination_against_kkt(
    seed: u64,
    n: usize,
    extra: usize,
    p_frac: f64,
) -> Result<(), TestCaseError> {
    let (mut g, dims) = random_soft_graph(seed, n, extra);
    let total: usize = dims.iter().sum();
    let p = ((total as f64 * p_frac) as usize).clamp(1, total - 1);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xdead_beef);
    // p hard rows, each over one or two random variables.
    let mut hard_factors = Vec::new();
    for _ in 0..p {
        let a = rng.random_range(0..n);
        let bk = rng.random_range(0..n);
        let ks: Vec<usize> = if a == bk { vec![a] } else { vec![a, bk] };
        let blocks = ks.iter().map(|&i| (k(i), random_mat(&mut rng, 1, dims[i]))).collect();
        hard_factors
            .push(JacobianFactor::new(blocks, vec![rng.random_range(-1.0..1.0)], vec![true]).unwrap());
    }
    let mut hard_graph = GaussianFactorGraph::new();
    for f in &hard_factors {
        hard_graph.add(f.clone());
        g.add(f.clone());
    }
    let order = order_of(n);
    let (c, d, _) = {
        let mut with_all = hard_graph.clone();
        // make sure every key is present for to_dense
        for i in 0..n {
            with_all.add(JacobianFactor::new(vec![(k(i), Mat::zeros(0, dims[i]))], vec![], vec![]).unwrap());
        }
        with_all.to_dense(&order).unwrap()
    };
    // Skip the rare draws where C is rank-deficient (a valid DependentConstraints case).
    let sv = c.as_ref().singular_values().unwrap();
    prop_assume!(sv.iter().copied().fold(f64::INFINITY, f64::min) > 1e-6);
    let mut soft_graph = GaussianFactorGraph::new();
    for f in g.factors().iter().filter(|f| !f.has_hard_rows()) {
        soft_graph.add(f.clone());
    }
    let (a, b, _) = soft_graph.to_dense(&order).unwrap();
    // KKT: [2AᵀA Cᵀ; C 0] [x; λ] = [2Aᵀb; d]
    let nn = total;
    let mut kkt = Mat::<f64>::zeros(nn + p, nn + p);
    let ata = a.transpose() * &a;
    let bcol = Col::from_fn(b.len(), |i| b[i]);
    let atb = a.transpose() * &bcol;
    let mut rhs = Col::<f64>::zeros(nn + p);
    for i in 0..nn {
        for j in 0..nn {
            kkt[(i, j)] = 2.0 * ata[(i, j)];
        }
        for j in 0..p {
            kkt[(i, nn + j)] = c[(j, i)];
            kkt[(nn + j, i)] = c[(j, i)];
        }
        rhs[i] = 2.0 * atb[i];
    }
    for j in 0..p {
        rhs[nn + j] = d[j];
    }
    let sol: Col<f64> = kkt.partial_piv_lu().solve(&rhs);
    let expected: Vec<f64> = (0..nn).map(|i| sol[i]).collect();
    let x = eliminate_sequential(&g, &Ordering::amd(&g).unwrap()).unwrap().back_substitute().unwrap();
    let got = flatten(&x, &order);
    // Both solutions are backward stable, so they may differ by about ε·κ(KKT): the bound
    // is 1e-9 for well-conditioned draws and grows with the condition number beyond 1e5.
    let kkt_sv = kkt.as_ref().singular_values().unwrap();
    let kappa = kkt_sv[0] / kkt_sv[kkt_sv.len() - 1];
    let tol = 1e-9_f64.max(1e-14 * kappa);
    prop_assert!(rel_diff(&got, &expected) < tol, "diff {} (κ {kappa:.1e})", rel_diff(&got, &expected));
    prop_assert!(g.constraint_violation(&x) < 1e-12, "violation {}", g.constraint_violation(&x));
    Ok(())
}

/// A draw with κ(KKT) large enough that the two solutions differ by 2.9e-9 (found by a random
/// run before the seed was fixed).
#[test]
fn direct_elimination_matches_kkt_on_an_ill_conditioned_draw() {
    check_direct_elimination_against_kkt(105089, 8, 0, 0.8685890068859743).unwrap();
}

proptest! {
    // A fixed seed: the same 48 cases on every run (CI must not be a lottery); change the seed
    // locally to explore more.
    #![proptest_config(ProptestConfig {
        cases: 48,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed_cf65),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    /// Sequential elimination (AMD and natural orders) equals the dense least-squares solution.
    #[test]
    fn elimination_matches_dense_least_squares(seed in 0u64..1_000_000, n in 2usize..14, extra in 0usize..20) {
        let (g, _) = random_soft_graph(seed, n, extra);
        let order = order_of(n);
        let (a, b, _) = g.to_dense(&order).unwrap();
        let expected = dense_lstsq(a.as_ref(), &b);
        for ordering in [Ordering::amd(&g).unwrap(), Ordering::natural(&g).unwrap()] {
            let x = eliminate_sequential(&g, &ordering).unwrap().back_substitute().unwrap();
            let got = flatten(&x, &order);
            prop_assert!(rel_diff(&got, &expected) < 1e-9, "diff {}", rel_diff(&got, &expected));
        }
    }

    /// Hard rows against the dense KKT solution, on random problems.
    #[test]
    fn direct_elimination_matches_kkt(seed in 0u64..1_000_000, n in 2usize..10, extra in 0usize..10, p_frac in 0.1f64..0.9) {
        check_direct_elimination_against_kkt(seed, n, extra, p_frac)?;
    }

    /// Partial elimination: the information of the remaining dense factor is the Schur
    /// complement of the full information matrix on the kept keys.
    #[test]
    fn partial_elimination_is_the_schur_complement(seed in 0u64..1_000_000, n in 3usize..12, extra in 0usize..16, kept in 1usize..3) {
        let (g, dims) = random_soft_graph(seed, n, extra);
        let kept = kept.min(n - 1);
        let eliminated: Vec<Key> = (0..n - kept).map(k).collect();
        let kept_keys: Vec<Key> = (n - kept..n).map(k).collect();
        let (net, rest) = eliminate_partial(&g, &eliminated).unwrap();
        prop_assert_eq!(net.len(), n - kept);
        let dense = rest.to_dense_factor(&kept_keys).unwrap();
        let order = order_of(n);
        let (a, _, _) = g.to_dense(&order).unwrap();
        let h = a.transpose() * &a;
        let ne: usize = dims[..n - kept].iter().sum();
        let nk: usize = dims[n - kept..].iter().sum();
        let hee = h.as_ref().submatrix(0, 0, ne, ne).to_owned();
        let hek = h.as_ref().submatrix(0, ne, ne, nk).to_owned();
        let hkk = h.as_ref().submatrix(ne, ne, nk, nk).to_owned();
        let y: Mat<f64> = hee.partial_piv_lu().solve(&hek);
        let schur = &hkk - hek.transpose() * &y;
        let info = dense.information();
        let scale = (0..nk).map(|i| schur[(i, i)].abs()).fold(1.0f64, f64::max);
        let diff = (0..nk).flat_map(|i| (0..nk).map(move |j| (i, j))).fold(0.0f64, |m, (i, j)| m.max((info[(i, j)] - schur[(i, j)]).abs()));
        prop_assert!(diff / scale < 1e-9, "diff {}", diff / scale);
        // Back-substituting the Bayes net with the kept keys' joint solution gives the full solution.
        let (a_full, b_full, _) = g.to_dense(&order).unwrap();
        let full = dense_lstsq(a_full.as_ref(), &b_full);
        let kept_solution = factorgraph::elimination::DenseFactor::clone(&dense);
        let xs = {
            let mut given = VectorValues::new();
            let mut o = ne;
            for (key, d) in &kept_solution.keys { given.insert(*key, full[o..o + d].to_vec()); o += d; }
            given
        };
        let x = net.back_substitute_given(xs).unwrap();
        prop_assert!(rel_diff(&flatten(&x, &order), &full) < 1e-9);
    }
}

/// Marginal covariance equals the block of the inverse information matrix.
#[test]
fn marginal_covariance_matches_dense_inverse() {
    let (g, dims) = random_soft_graph(7, 8, 12);
    let order = order_of(8);
    let (a, _, _) = g.to_dense(&order).unwrap();
    let h = a.transpose() * &a;
    let n = h.nrows();
    let inv: Mat<f64> = h.partial_piv_lu().solve(Mat::<f64>::identity(n, n));
    let keys = [k(2), k(5)];
    let cov = marginal_covariance(&g, &keys).unwrap();
    let off = |i: usize| dims[..i].iter().sum::<usize>();
    let idx: Vec<usize> =
        [2usize, 5].iter().flat_map(|&v| (off(v)..off(v) + dims[v]).collect::<Vec<_>>()).collect();
    for (ci, &i) in idx.iter().enumerate() {
        for (cj, &j) in idx.iter().enumerate() {
            assert!((cov[(ci, cj)] - inv[(i, j)]).abs() < 1e-9 * inv[(i, i)].abs().max(1.0));
        }
    }
}

/// One sparse Cholesky factorisation, many right-hand sides: each solution of
/// `(AᵀA + λI) x = b` equals the dense one, and the loaded system's own `Aᵀb` gives what
/// `solve` gives; a right-hand side for an unknown key or of the wrong size is an error.
#[test]
fn solve_many_matches_dense_solves() {
    use factorgraph::sparse::SparseNormalEquations;
    let (g, dims) = random_soft_graph(11, 9, 14);
    let order = order_of(9);
    let (a, b, _) = g.to_dense(&order).unwrap();
    let n = a.ncols();
    let lambda = 0.3;
    let h = a.transpose() * &a + Mat::<f64>::identity(n, n) * lambda;
    let mut sparse = SparseNormalEquations::new();
    sparse.load(&g).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut rhs: Vec<VectorValues> = (0..3)
        .map(|_| {
            order
                .iter()
                .zip(&dims)
                .map(|(key, &d)| (*key, (0..d).map(|_| rng.random_range(-1.0..1.0)).collect()))
                .collect()
        })
        .collect();
    // A sparse right-hand side: the keys it lacks are zero.
    rhs.push([(k(4), vec![1.0; dims[4]])].into_iter().collect());
    let atb: Vec<f64> = (0..n).map(|i| (0..a.nrows()).map(|r| a[(r, i)] * b[r]).sum()).collect();
    rhs.push({
        let mut v = VectorValues::new();
        let mut o = 0;
        for (key, &d) in order.iter().zip(&dims) {
            v.insert(*key, atb[o..o + d].to_vec());
            o += d;
        }
        v
    });
    let solutions = sparse.solve_many(lambda, &rhs).unwrap();
    for (x, r) in solutions.iter().zip(&rhs) {
        let mut dense_rhs = Col::<f64>::zeros(n);
        let mut o = 0;
        for (key, &d) in order.iter().zip(&dims) {
            if let Some(v) = r.get(*key) {
                for (i, vi) in v.iter().enumerate() {
                    dense_rhs[o + i] = *vi;
                }
            }
            o += d;
        }
        let expected: Col<f64> = h.partial_piv_lu().solve(&dense_rhs);
        let expected: Vec<f64> = expected.iter().copied().collect();
        assert!(rel_diff(&flatten(x, &order), &expected) < 1e-10);
    }
    let own = sparse.solve(lambda).unwrap();
    assert!(rel_diff(&flatten(&own, &order), &flatten(&solutions[4], &order)) < 1e-12);
    let unknown: VectorValues = [(k(99), vec![1.0])].into_iter().collect();
    assert!(matches!(sparse.solve_many(lambda, &[unknown]), Err(FactorGraphError::KeyNotFound(_))));
    let wrong: VectorValues = [(k(0), vec![1.0; dims[0] + 1])].into_iter().collect();
    assert!(matches!(sparse.solve_many(lambda, &[wrong]), Err(FactorGraphError::DimensionMismatch { .. })));
}

fn eye(d: usize) -> Mat<f64> {
    Mat::identity(d, d)
}

/// A variable partly fixed by a hard row, with a hard row beyond its dimension that carries on
/// to the separator.
///
///   x0 (2D) --hard: x0[0] = 1, and x0[1] + x1 = 3 carried--  x1 (1D)
#[test]
fn partially_fixed_variable_and_carried_hard_rows() {
    let x0 = k(0);
    let x1 = k(1);
    let mut g = GaussianFactorGraph::new();
    // hard: x0[0] = 1
    g.add(
        JacobianFactor::new(
            vec![(x0, Mat::from_fn(1, 2, |_, j| if j == 0 { 1.0 } else { 0.0 }))],
            vec![1.0],
            vec![true],
        )
        .unwrap(),
    );
    // hard: x0[0] + x0[1] + x1 = 4 (two hard rows touch x0: more than fix x0[0])
    g.add(
        JacobianFactor::new(vec![(x0, Mat::from_fn(1, 2, |_, _| 1.0)), (x1, eye(1))], vec![4.0], vec![true])
            .unwrap(),
    );
    // soft: x0 ≈ (0, 0), x1 ≈ 0
    g.add(JacobianFactor::new(vec![(x0, eye(2))], vec![0.0, 0.0], vec![]).unwrap());
    g.add(JacobianFactor::new(vec![(x1, eye(1))], vec![0.0], vec![]).unwrap());
    let x =
        eliminate_sequential(&g, &Ordering::new(vec![x0, x1]).unwrap()).unwrap().back_substitute().unwrap();
    // x0[0] = 1 exactly; x0[1] + x1 = 3 with both weighted equally: 1.5 each.
    assert!((x.get(x0).unwrap()[0] - 1.0).abs() < 1e-14);
    assert!((x.get(x0).unwrap()[1] - 1.5).abs() < 1e-12);
    assert!((x.get(x1).unwrap()[0] - 1.5).abs() < 1e-12);
    // The other order (x1 first) gives the same.
    let y =
        eliminate_sequential(&g, &Ordering::new(vec![x1, x0]).unwrap()).unwrap().back_substitute().unwrap();
    assert!((y.get(x1).unwrap()[0] - 1.5).abs() < 1e-12);
}

#[test]
fn dependent_and_inconsistent_hard_rows_are_errors() {
    let x0 = k(0);
    let build = |second_rhs: f64| {
        let mut g = GaussianFactorGraph::new();
        g.add(JacobianFactor::new(vec![(x0, eye(1))], vec![1.0], vec![true]).unwrap());
        g.add(
            JacobianFactor::new(vec![(x0, Mat::from_fn(1, 1, |_, _| 2.0))], vec![second_rhs], vec![true])
                .unwrap(),
        );
        g
    };
    let dep = eliminate_sequential(&build(2.0), &Ordering::new(vec![x0]).unwrap());
    assert_eq!(dep.unwrap_err(), FactorGraphError::DependentConstraints { near: x0 });
    let inc = eliminate_sequential(&build(3.0), &Ordering::new(vec![x0]).unwrap());
    assert_eq!(inc.unwrap_err(), FactorGraphError::InconsistentConstraints { near: x0 });
}

/// Gauge freedom: two variables only related to each other (no prior).
#[test]
fn rank_deficiency_names_the_variable() {
    let (a, b) = (k(0), k(1));
    let mut g = GaussianFactorGraph::new();
    g.add(JacobianFactor::new(vec![(a, eye(2)), (b, -eye(2))], vec![1.0, 0.0], vec![]).unwrap());
    let err = eliminate_sequential(&g, &Ordering::new(vec![a, b]).unwrap()).unwrap_err();
    assert_eq!(err, FactorGraphError::RankDeficient { near: b });
    // A variable observed in one direction only.
    let mut g2 = GaussianFactorGraph::new();
    g2.add(JacobianFactor::new(vec![(a, Mat::from_fn(1, 2, |_, j| j as f64))], vec![1.0], vec![]).unwrap());
    assert_eq!(
        eliminate_sequential(&g2, &Ordering::new(vec![a]).unwrap()).unwrap_err(),
        FactorGraphError::RankDeficient { near: a }
    );
}

#[test]
fn bad_linear_input_is_an_error() {
    let a = k(0);
    assert!(matches!(
        JacobianFactor::new(vec![(a, eye(2))], vec![1.0], vec![]),
        Err(FactorGraphError::DimensionMismatch { .. })
    ));
    assert!(matches!(
        JacobianFactor::new(vec![(a, eye(1))], vec![f64::NAN], vec![]),
        Err(FactorGraphError::NonFinite { .. })
    ));
    assert!(matches!(
        JacobianFactor::new(vec![(a, eye(1)), (a, eye(1))], vec![0.0], vec![]),
        Err(FactorGraphError::DuplicateKey(_))
    ));
    let mut g = GaussianFactorGraph::new();
    g.add(JacobianFactor::new(vec![(a, eye(1))], vec![0.0], vec![]).unwrap());
    g.add(JacobianFactor::new(vec![(a, eye(2))], vec![0.0, 0.0], vec![]).unwrap());
    assert!(matches!(g.dims(), Err(FactorGraphError::DimensionMismatch { .. })));
    let mut g2 = GaussianFactorGraph::new();
    g2.add(JacobianFactor::new(vec![(a, eye(1))], vec![0.0], vec![]).unwrap());
    assert!(matches!(
        eliminate_sequential(&g2, &Ordering::new(vec![a, k(9)]).unwrap()),
        Err(FactorGraphError::InvalidOrdering(_))
    ));
    assert!(matches!(eliminate_partial(&g2, &[k(9)]), Err(FactorGraphError::KeyNotFound(_))));
    assert!(g2.to_dense_factor(&[]).is_err());
}

/// The decrease of the linear model a damped step predicts, `½ (δᵀAᵀb + λ‖δ‖²)`, equals
/// `½‖b‖² − ½‖b − Aδ‖²` evaluated factor by factor; and reloading a system of the same structure
/// with new numbers reuses the symbolic factorisation and solves as a fresh back end does.
#[test]
fn predicted_decrease_and_reloads_match_direct_evaluation() {
    use factorgraph::sparse::SparseNormalEquations;
    let mut sparse = SparseNormalEquations::new();
    let order = order_of(8);
    for (s, seed) in [5, 6, 7].into_iter().enumerate() {
        let (g, _) = random_soft_graph(seed, 8, 12);
        // The same structure, other numbers.
        let mut scaled = GaussianFactorGraph::new();
        for f in g.factors() {
            let blocks = (0..f.keys().len()).map(|i| (f.keys()[i], f.block(i).to_owned() * 1.5)).collect();
            scaled.add(
                JacobianFactor::new(blocks, f.rhs().iter().map(|v| v - 0.25).collect(), vec![]).unwrap(),
            );
        }
        for g in [&g, &scaled] {
            sparse.load(g).unwrap();
            for lambda in [0.0, 1e-3, 2.0] {
                let delta = sparse.solve(lambda).unwrap();
                let predicted = sparse.predicted_decrease(&delta, lambda).unwrap();
                let direct = g.error(&VectorValues::new()) - g.error(&delta);
                assert!(
                    (predicted - direct).abs() < 1e-10 * direct.abs().max(1.0),
                    "{predicted} vs {direct}"
                );
                let mut fresh = SparseNormalEquations::new();
                fresh.load(g).unwrap();
                let expected = flatten(&fresh.solve(lambda).unwrap(), &order);
                assert!(rel_diff(&flatten(&delta, &order), &expected) < 1e-14);
            }
        }
        assert_eq!(sparse.symbolic_builds(), s + 1);
    }
}

/// A graph of the structure of `g` (the same keys, rows and hard flags) with other numbers.
fn renumbered(g: &GaussianFactorGraph, seed: u64) -> GaussianFactorGraph {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut h = GaussianFactorGraph::new();
    for f in g.factors() {
        let blocks = f
            .keys()
            .iter()
            .enumerate()
            .map(|(i, key)| (*key, random_mat(&mut rng, f.rows(), f.block_dim(i))))
            .collect();
        let b = (0..f.rows()).map(|_| rng.random_range(-1.0..1.0)).collect();
        h.add(JacobianFactor::new(blocks, b, f.hard_rows().to_vec()).unwrap());
    }
    h
}

/// One plan, made for one graph, eliminates other graphs of its structure exactly as a fresh
/// elimination does (the dense least-squares solution), with and without damping; a graph of
/// another structure is refused. 60 variables and 240 factors make separators wide enough for
/// the plan to group keys into one step.
#[test]
fn an_elimination_plan_serves_every_graph_of_its_structure() {
    let (g, _) = random_soft_graph(11, 60, 240);
    let order = order_of(60);
    let mut plan = EliminationPlan::new(&g, &Ordering::amd(&g).unwrap()).unwrap();
    for seed in 0..3 {
        let h = renumbered(&g, seed);
        assert!(plan.fits(&h));
        let (a, b, _) = h.to_dense(&order).unwrap();
        let net = plan.eliminate(&h, 0.0).unwrap();
        assert!(net.len() < 60, "some steps eliminate several keys");
        let planned = flatten(&net.back_substitute().unwrap(), &order);
        assert!(rel_diff(&planned, &dense_lstsq(a.as_ref(), &b)) < 1e-9);
        // Damping λ is the rows √λ I on every variable.
        let lambda: f64 = 0.7;
        let mut damped = h.clone();
        for (key, d) in h.dims().unwrap() {
            let rows = Mat::from_fn(d, d, |i, j| if i == j { lambda.sqrt() } else { 0.0 });
            damped.add(JacobianFactor::new(vec![(key, rows)], vec![0.0; d], vec![]).unwrap());
        }
        let (a, b, _) = damped.to_dense(&order).unwrap();
        let x = plan.eliminate(&h, lambda).unwrap().back_substitute().unwrap();
        assert!(rel_diff(&flatten(&x, &order), &dense_lstsq(a.as_ref(), &b)) < 1e-9);
        // What the QR left out is the damped least-squares residual at the solution.
        let residual = 2.0 * damped.error(&x);
        assert!((plan.discarded().unwrap() - residual).abs() < 1e-9 * residual.max(1.0));
    }
    // Direct elimination does not track it.
    let mut hard = g.clone();
    hard.add(
        JacobianFactor::new(
            vec![(k(0), random_mat(&mut ChaCha8Rng::seed_from_u64(5), 1, g.dims().unwrap()[&k(0)]))],
            vec![0.5],
            vec![true],
        )
        .unwrap(),
    );
    let mut plan_hard = EliminationPlan::new(&hard, &Ordering::amd(&hard).unwrap()).unwrap();
    plan_hard.eliminate(&hard, 0.0).unwrap();
    assert_eq!(plan_hard.discarded(), None);
    // The error at zero without the matrices: the same bits as evaluating it, hard rows left out.
    for graph in [&g, &hard] {
        assert_eq!(graph.error_at_zero().to_bits(), graph.error(&VectorValues::new()).to_bits());
    }
    let (other, _) = random_soft_graph(12, 60, 240);
    assert!(!plan.fits(&other));
    assert!(matches!(plan.eliminate(&other, 0.0), Err(FactorGraphError::InvalidOrdering(_))));
}

/// A step whose rows all become conditional rows leaves no factor on its separator; the later
/// steps that the plan gave that factor to go on without it.
#[test]
fn a_step_that_leaves_no_rows_hands_on_no_factor() {
    let (x0, x1) = (k(0), k(1));
    let mut g = GaussianFactorGraph::new();
    g.add(
        JacobianFactor::new(
            vec![(x0, Mat::from_fn(1, 1, |_, _| 2.0)), (x1, Mat::from_fn(1, 1, |_, _| -1.0))],
            vec![1.0],
            vec![],
        )
        .unwrap(),
    );
    g.add(JacobianFactor::new(vec![(x1, Mat::from_fn(1, 1, |_, _| 1.0))], vec![3.0], vec![]).unwrap());
    let mut plan = EliminationPlan::new(&g, &Ordering::new(vec![x0, x1]).unwrap()).unwrap();
    let x = plan.eliminate(&g, 0.0).unwrap().back_substitute().unwrap();
    assert!((x.get(x1).unwrap()[0] - 3.0).abs() < 1e-14);
    assert!((x.get(x0).unwrap()[0] - 2.0).abs() < 1e-14);
    let (net, rest) = EliminationPlan::partial(&g, &[x0]).unwrap().eliminate_partial(&g).unwrap();
    assert_eq!(net.len(), 1);
    assert_eq!(rest.len(), 1, "only the prior on x1 is left");
}

/// `g` with new right-hand sides and the same matrices.
fn with_new_rhs(g: &GaussianFactorGraph, seed: u64) -> GaussianFactorGraph {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut h = GaussianFactorGraph::new();
    for f in g.factors() {
        let blocks = f.keys().iter().enumerate().map(|(i, key)| (*key, f.block(i).to_owned())).collect();
        let b = (0..f.rows()).map(|_| rng.random_range(-1.0..1.0)).collect();
        h.add(JacobianFactor::new(blocks, b, vec![]).unwrap());
    }
    h
}

/// `Rᵀd` of a factor graph on its keys (`Aᵀb`).
fn rhs_gradient(g: &GaussianFactorGraph, order: &[Key]) -> Vec<f64> {
    let (a, b, _) = g.to_dense(order).unwrap();
    (0..a.ncols()).map(|c| (0..a.nrows()).map(|r| a[(r, c)] * b[r]).sum()).collect()
}

proptest! {
    /// A net refitted to a graph with the same matrices and new right-hand sides is the net a
    /// fresh partial elimination of that graph gives (the same `R` and `S`, hence the same `d`),
    /// and the gradient it leaves on the kept keys is the one the fresh remaining factor carries.
    #[test]
    fn a_refitted_net_is_the_elimination_of_the_new_right_hand_sides(seed in 0u64..1_000_000, n in 3usize..12, extra in 0usize..16, kept in 1usize..3) {
        let (g, _) = random_soft_graph(seed, n, extra);
        let kept = kept.min(n - 1);
        let eliminated: Vec<Key> = (0..n - kept).map(k).collect();
        let kept_keys: Vec<Key> = (n - kept..n).map(k).collect();
        let (net, _) = eliminate_partial(&g, &eliminated).unwrap();
        let h = with_new_rhs(&g, seed ^ 0x5eed);
        let (fresh, rest) = eliminate_partial(&h, &eliminated).unwrap();
        let (refitted, left) = net.refit(h.factors()).unwrap();
        prop_assert_eq!(refitted.len(), fresh.len());
        for (a, b) in refitted.conditionals().iter().zip(fresh.conditionals()) {
            prop_assert_eq!(a.r(), b.r());
            prop_assert!(rel_diff(a.d(), b.d()) < 1e-9, "d {:?} against {:?}", a.d(), b.d());
        }
        let want = rhs_gradient(&rest, &kept_keys);
        let got = flatten(&left, &kept_keys);
        prop_assert!(rel_diff(&got, &want) < 1e-9, "left {:?} against {:?}", got, want);
    }
}

/// Refitting refuses hard rows.
#[test]
fn refitting_refuses_hard_rows() {
    let a = JacobianFactor::new(vec![(k(0), eye(1)), (k(1), eye(1))], vec![1.0], vec![true]).unwrap();
    let mut g = GaussianFactorGraph::new();
    g.add(a);
    g.add(JacobianFactor::new(vec![(k(1), eye(1))], vec![0.5], vec![]).unwrap());
    let (net, _) = eliminate_partial(&g, &[k(0)]).unwrap();
    assert!(matches!(net.refit(g.factors()), Err(factorgraph::FactorGraphError::Unsupported(_))));
}

/// The sparse Cholesky's normal equations of a graph with a wide dense factor (its products from
/// one `AᵀA`, as a contributed map's are) solve as the dense normal equations do.
#[test]
fn a_wide_factor_loads_the_same_normal_equations() {
    use factorgraph::sparse::SparseNormalEquations;
    let (mut g, dims) = random_soft_graph(5, 24, 20);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let wide: Vec<usize> = (0..24).step_by(2).collect();
    let width: usize = wide.iter().map(|&i| dims[i]).sum();
    let rows = width + 3;
    let blocks = wide.iter().map(|&i| (k(i), random_mat(&mut rng, rows, dims[i]))).collect();
    let b = (0..rows).map(|_| rng.random_range(-1.0..1.0)).collect();
    g.add(JacobianFactor::new(blocks, b, vec![]).unwrap());
    let order = order_of(24);
    let (a, b, _) = g.to_dense(&order).unwrap();
    let mut sparse = SparseNormalEquations::new();
    sparse.load(&g).unwrap();
    let x = sparse.solve(0.0).unwrap();
    assert!(width >= 16, "the factor is wide enough for the dense product ({width} columns)");
    assert!(rel_diff(&flatten(&x, &order), &dense_lstsq(a.as_ref(), &b)) < 1e-10);
}
