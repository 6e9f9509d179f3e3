//! The QP subproblem `min_d ‖A d − b‖²  s.t.  C d = e` and its solvers.
//!
//! Multipliers follow one convention everywhere: the KKT conditions are
//! `2Aᵀ(A d − b) + Cᵀλ = 0`, `C d = e` (Clarabel's `z` for a zero cone, with `P = 2AᵀA`,
//! `q = −2Aᵀb`, is exactly this `λ`).

use crate::error::{Result, SqpError};
use factorgraph::{
    FactorGraphError, GaussianFactorGraph, JacobianFactor, Key, Ordering, VectorValues, eliminate_sequential,
};
use faer::prelude::*;
use faer::sparse::{SparseColMat, Triplet};
use faer::{Mat, Side};
use std::collections::BTreeMap;

/// A QP subproblem: soft rows `‖A d − b‖²` and one block of hard rows `C_i d = e_i` per
/// constraint factor.
#[derive(Debug, Clone, Default)]
pub struct QpProblem {
    /// The objective's linear factors (no hard rows).
    pub objective: GaussianFactorGraph,
    /// One factor per constraint, every row hard: `C_i d = e_i`.
    pub constraints: Vec<JacobianFactor>,
}

/// A QP solution.
#[derive(Debug, Clone, PartialEq)]
pub struct QpSolution {
    /// The step `d`.
    pub step: VectorValues,
    /// `λ_i` per constraint factor (length = its rows).
    pub multipliers: Vec<Vec<f64>>,
}

/// Column layout of the QP's variables: key → (offset, dimension), in key order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Layout {
    /// Offset and dimension per key.
    pub columns: BTreeMap<Key, (usize, usize)>,
    /// Total dimension.
    pub n: usize,
}

impl QpProblem {
    /// The variables and their columns.
    ///
    /// # Errors
    /// [`SqpError::FactorGraph`] if two factors disagree on a key's dimension.
    pub fn layout(&self) -> Result<Layout> {
        let mut dims = self.objective.dims()?;
        for c in &self.constraints {
            for (i, k) in c.keys().iter().enumerate() {
                if let Some(old) = dims.insert(*k, c.block_dim(i))
                    && old != c.block_dim(i)
                {
                    return Err(SqpError::FactorGraph(FactorGraphError::DimensionMismatch {
                        key: *k,
                        expected: old,
                        found: c.block_dim(i),
                    }));
                }
            }
        }
        let mut columns = BTreeMap::new();
        let mut n = 0;
        for (k, d) in dims {
            columns.insert(k, (n, d));
            n += d;
        }
        Ok(Layout { columns, n })
    }

    /// Total number of constraint rows.
    pub fn constraint_rows(&self) -> usize {
        self.constraints.iter().map(|c| c.rows()).sum()
    }

    /// `‖C d − e‖_∞`.
    pub fn constraint_residual(&self, d: &VectorValues) -> f64 {
        self.constraints
            .iter()
            .map(|c| c.residual(d).iter().fold(0.0f64, |m, v| m.max(v.abs())))
            .fold(0.0, f64::max)
    }

    /// `‖2Aᵀ(A d − b) + Cᵀλ‖_∞`: the QP's stationarity residual.
    pub fn kkt_residual(&self, s: &QpSolution) -> f64 {
        let mut g = self.objective.gradient(&s.step).scaled(2.0);
        for (c, l) in self.constraints.iter().zip(&s.multipliers) {
            add_transpose_times(c, l, &mut g);
        }
        g.norm_inf()
    }
}

/// `g += C_iᵀ λ_i`.
pub fn add_transpose_times(c: &JacobianFactor, lambda: &[f64], g: &mut VectorValues) {
    for (i, k) in c.keys().iter().enumerate() {
        let blk = c.block(i);
        let mut v = vec![0.0; blk.ncols()];
        for col in 0..blk.ncols() {
            for (row, l) in lambda.iter().enumerate() {
                v[col] += blk[(row, col)] * l;
            }
        }
        match g.get_mut(*k) {
            Some(e) => e.iter_mut().zip(&v).for_each(|(a, b)| *a += b),
            None => g.insert(*k, v),
        }
    }
}

/// The stacked constraint matrix `C` (rows in constraint order) as a sparse matrix.
fn constraint_matrix(
    constraints: &[JacobianFactor],
    layout: &Layout,
) -> Result<(SparseColMat<usize, f64>, Vec<usize>)> {
    let mut trips = Vec::new();
    let mut starts = Vec::with_capacity(constraints.len() + 1);
    let mut row = 0;
    for c in constraints {
        starts.push(row);
        for (i, k) in c.keys().iter().enumerate() {
            let (o, _) = layout.columns[k];
            let blk = c.block(i);
            for col in 0..blk.ncols() {
                for r in 0..blk.nrows() {
                    let v = blk[(r, col)];
                    if v != 0.0 {
                        trips.push(Triplet::new(row + r, o + col, v));
                    }
                }
            }
        }
        row += c.rows();
    }
    starts.push(row);
    let m = SparseColMat::try_new_from_triplets(row, layout.n, &trips)
        .map_err(|e| SqpError::InvalidParameter(format!("constraint matrix: {e:?}")))?;
    Ok((m, starts))
}

/// Least-squares multipliers: `λ = argmin ‖g + Cᵀλ‖`, from `(C Cᵀ) λ = −C g` (sparse Cholesky).
///
/// # Errors
/// [`SqpError::DependentConstraints`] if `C Cᵀ` is singular (LICQ fails).
pub fn least_squares_multipliers(
    constraints: &[JacobianFactor],
    layout: &Layout,
    g: &VectorValues,
) -> Result<Vec<Vec<f64>>> {
    if constraints.is_empty() {
        return Ok(vec![]);
    }
    let (c, starts) = constraint_matrix(constraints, layout)?;
    let gv = Col::<f64>::from_fn(layout.n, |_| 0.0);
    let mut gv = gv;
    for (k, v) in g.iter() {
        if let Some(&(o, _)) = layout.columns.get(&k) {
            for (i, x) in v.iter().enumerate() {
                gv[o + i] = *x;
            }
        }
    }
    let ct = c.transpose().to_col_major().map_err(|e| SqpError::InvalidParameter(format!("{e:?}")))?;
    let cct = &c * &ct;
    let rhs: Col<f64> = -(&c * &gv);
    let near = constraints[0].keys()[0];
    let llt = cct.sp_cholesky(Side::Lower).map_err(|_| SqpError::DependentConstraints {
        constraints: dependent_constraints(constraints, layout),
        near,
    })?;
    let lambda = llt.solve(&rhs);
    if lambda.iter().any(|v| !v.is_finite()) {
        return Err(SqpError::DependentConstraints {
            constraints: dependent_constraints(constraints, layout),
            near,
        });
    }
    Ok(starts.windows(2).map(|w| (w[0]..w[1]).map(|i| lambda[i]).collect()).collect())
}

/// Indices of constraint factors with a row that is a linear combination of earlier rows
/// (Gram-Schmidt on dense rows; empty for problems too large to check densely).
pub fn dependent_constraints(constraints: &[JacobianFactor], layout: &Layout) -> Vec<usize> {
    let rows: usize = constraints.iter().map(|c| c.rows()).sum();
    if rows.saturating_mul(layout.n) > 20_000_000 {
        return vec![];
    }
    let mut basis: Vec<Vec<f64>> = Vec::new();
    let mut out = Vec::new();
    for (ci, c) in constraints.iter().enumerate() {
        for r in 0..c.rows() {
            let mut v = vec![0.0; layout.n];
            for (i, k) in c.keys().iter().enumerate() {
                let (o, _) = layout.columns[k];
                for col in 0..c.block_dim(i) {
                    v[o + col] = c.block(i)[(r, col)];
                }
            }
            let norm0 = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            for b in &basis {
                let d: f64 = v.iter().zip(b).map(|(a, b)| a * b).sum();
                v.iter_mut().zip(b).for_each(|(a, b)| *a -= d * b);
            }
            let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm <= 1e-9 * norm0.max(1e-300) {
                if out.last() != Some(&ci) {
                    out.push(ci);
                }
            } else {
                basis.push(v.into_iter().map(|x| x / norm).collect());
            }
        }
    }
    out
}

/// A QP solver.
pub trait QpSolver {
    /// Solves the QP.
    ///
    /// # Errors
    /// [`SqpError::Infeasible`], [`SqpError::DependentConstraints`], [`SqpError::Unconstrained`],
    /// and back-end specific failures.
    fn solve(&mut self, qp: &QpProblem) -> Result<QpSolution>;
}

/// Which QP solver the SQP iteration uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub enum QpBackend {
    /// Variable elimination with the constraints eliminated directly (the paper's method).
    #[default]
    DirectElimination,
    /// Clarabel's interior-point method on the same QP (a cross-check).
    Clarabel,
    /// A dense KKT solve (small problems; a test oracle).
    DenseKkt,
    /// Constraints with an explicit variable substituted into the objective, then sparse
    /// Cholesky on the reduced least squares ([`ExplicitSubstitution`]); direct elimination
    /// for a QP where some constraint has none.
    ExplicitSubstitution,
}

impl QpBackend {
    /// A solver of this kind.
    pub fn solver(self) -> Box<dyn QpSolver> {
        match self {
            QpBackend::DirectElimination => Box::new(DirectElimination::default()),
            QpBackend::Clarabel => Box::new(ClarabelQp::default()),
            QpBackend::DenseKkt => Box::new(DenseKkt),
            QpBackend::ExplicitSubstitution => Box::new(ExplicitSubstitution::default()),
        }
    }
}

/// Direct elimination: the constraint rows enter `factorgraph`'s elimination as hard rows; the
/// multipliers are recovered afterwards by least squares on `2Aᵀ(Ad − b) + Cᵀλ = 0`.
#[derive(Debug, Default)]
pub struct DirectElimination {
    ordering: Option<(Vec<Vec<Key>>, Ordering)>,
}

impl QpSolver for DirectElimination {
    fn solve(&mut self, qp: &QpProblem) -> Result<QpSolution> {
        let layout = qp.layout()?;
        let mut graph = qp.objective.clone();
        for c in &qp.constraints {
            graph.add(c.clone());
        }
        let structure: Vec<Vec<Key>> = graph.factors().iter().map(|f| f.keys().to_vec()).collect();
        let ordering = match &self.ordering {
            Some((s, o)) if *s == structure => o.clone(),
            _ => {
                let o = Ordering::amd(&graph)?;
                self.ordering = Some((structure, o.clone()));
                o
            }
        };
        let net = eliminate_sequential(&graph, &ordering).map_err(|e| match SqpError::from(e) {
            SqpError::DependentConstraints { near, .. } => SqpError::DependentConstraints {
                constraints: dependent_constraints(&qp.constraints, &layout),
                near,
            },
            other => other,
        })?;
        let step = net.back_substitute()?;
        let g = qp.objective.gradient(&step).scaled(2.0);
        let multipliers = least_squares_multipliers(&qp.constraints, &layout, &g)?;
        Ok(QpSolution { step, multipliers })
    }
}

/// Direct elimination done up front: a constraint `C_i d = e_i` whose block on some variable
/// `k` is square and invertible, `k` in no other constraint, gives `d_k = B⁻¹(e_i − Σ_j C_j
/// d_j)`. Substituted into every objective factor on `k`, it leaves an unconstrained least
/// squares on the other variables, solved by sparse Cholesky of its normal equations (symbolic
/// factorisation kept while the structure stays). The frame constraints of the map merge are of
/// this kind (`k` the robot's copy `l^r`, `B = −I`), and the reduced problem is the merge by
/// substitution's. The multipliers come from the explicit variables' KKT rows, `λ_i = −B⁻ᵀ g_k`
/// (exact: `k` is in no other constraint). A QP with a
/// constraint that has no such variable goes to [`DirectElimination`] whole.
#[derive(Default)]
pub struct ExplicitSubstitution {
    normal: factorgraph::sparse::SparseNormalEquations,
    fallback: DirectElimination,
}

impl std::fmt::Debug for ExplicitSubstitution {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ExplicitSubstitution")
    }
}

/// `d_k = B⁻¹ e − Σ_j (B⁻¹ C_j) d_j` for one explicit constraint (the `index`-th), with `B⁻¹`.
struct Explicit {
    index: usize,
    inverse: nalgebra::DMatrix<f64>,
    offset: nalgebra::DVector<f64>,
    terms: Vec<(Key, nalgebra::DMatrix<f64>)>,
}

impl ExplicitSubstitution {
    /// The explicit variable of each constraint, if every constraint has one.
    fn explicit(qp: &QpProblem) -> Option<BTreeMap<Key, Explicit>> {
        let mut count: BTreeMap<Key, usize> = BTreeMap::new();
        for c in &qp.constraints {
            for k in c.keys() {
                *count.entry(*k).or_default() += 1;
            }
        }
        let mut out = BTreeMap::new();
        for (index, c) in qp.constraints.iter().enumerate() {
            let found = (0..c.keys().len()).rev().find_map(|i| {
                let k = c.keys()[i];
                if c.block_dim(i) != c.rows() || count[&k] != 1 || out.contains_key(&k) {
                    return None;
                }
                let inverse = factorgraph::linalg::to_nalgebra(c.block(i)).try_inverse()?;
                inverse.iter().all(|v| v.is_finite()).then_some((i, k, inverse))
            });
            let (i, k, inverse) = found?;
            let offset = &inverse * nalgebra::DVector::from_column_slice(c.rhs());
            let terms = (0..c.keys().len())
                .filter(|&j| j != i)
                .map(|j| (c.keys()[j], -(&inverse * factorgraph::linalg::to_nalgebra(c.block(j)))))
                .collect();
            out.insert(k, Explicit { index, inverse, offset, terms });
        }
        Some(out)
    }
}

impl QpSolver for ExplicitSubstitution {
    fn solve(&mut self, qp: &QpProblem) -> Result<QpSolution> {
        let Some(explicit) = Self::explicit(qp) else { return self.fallback.solve(qp) };
        let mut reduced = GaussianFactorGraph::new();
        for f in qp.objective.factors() {
            if !f.keys().iter().any(|k| explicit.contains_key(k)) {
                reduced.add(f.clone());
                continue;
            }
            let rows = f.rows();
            let mut blocks: BTreeMap<Key, nalgebra::DMatrix<f64>> = BTreeMap::new();
            let mut rhs = nalgebra::DVector::from_column_slice(f.rhs());
            for (i, k) in f.keys().iter().enumerate() {
                let a = factorgraph::linalg::to_nalgebra(f.block(i));
                match explicit.get(k) {
                    None => {
                        let b = blocks.entry(*k).or_insert_with(|| nalgebra::DMatrix::zeros(rows, a.ncols()));
                        *b += a;
                    }
                    Some(e) => {
                        rhs -= &a * &e.offset;
                        for (j, m) in &e.terms {
                            let contribution = &a * m;
                            let b = blocks
                                .entry(*j)
                                .or_insert_with(|| nalgebra::DMatrix::zeros(rows, contribution.ncols()));
                            *b += contribution;
                        }
                    }
                }
            }
            let blocks: Vec<(Key, Mat<f64>)> =
                blocks.into_iter().map(|(k, m)| (k, factorgraph::linalg::to_faer(&m))).collect();
            if !blocks.is_empty() {
                reduced.add(JacobianFactor::new(blocks, rhs.iter().copied().collect(), vec![])?);
            }
        }
        self.normal.load(&reduced)?;
        let mut step = self.normal.solve(0.0)?;
        for (k, e) in &explicit {
            let mut d = e.offset.clone();
            for (j, m) in &e.terms {
                let dj = step.get(*j).map_or_else(
                    || nalgebra::DVector::zeros(m.ncols()),
                    nalgebra::DVector::from_column_slice,
                );
                d += m * dj;
            }
            step.insert(*k, d.iter().copied().collect());
        }
        // The explicit variable k is in its constraint only, so the KKT row of k,
        // g_k + Bᵀλ = 0, gives that constraint's multipliers: λ = −B⁻ᵀ g_k.
        let g = qp.objective.gradient(&step).scaled(2.0);
        let mut multipliers = vec![Vec::new(); qp.constraints.len()];
        for (k, e) in &explicit {
            let gk = g.get(*k).map_or_else(
                || nalgebra::DVector::zeros(e.inverse.nrows()),
                nalgebra::DVector::from_column_slice,
            );
            multipliers[e.index] = (-(e.inverse.transpose() * gk)).iter().copied().collect();
        }
        Ok(QpSolution { step, multipliers })
    }
}

/// Clarabel on `min ½ dᵀ(2AᵀA)d − 2bᵀA d  s.t.  C d = e` (zero cone), tight tolerances.
#[derive(Debug)]
pub struct ClarabelQp {
    /// Gap and feasibility tolerance (default 1e-12).
    pub tolerance: f64,
}

impl Default for ClarabelQp {
    fn default() -> Self {
        ClarabelQp { tolerance: 1e-12 }
    }
}

impl QpSolver for ClarabelQp {
    fn solve(&mut self, qp: &QpProblem) -> Result<QpSolution> {
        use clarabel::algebra::CscMatrix;
        use clarabel::solver::{
            DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT, ZeroConeT,
        };
        let layout = qp.layout()?;
        let n = layout.n;
        // P = 2AᵀA (upper triangle), q = −2Aᵀb.
        let mut p_entries: BTreeMap<(usize, usize), f64> = BTreeMap::new();
        let mut q = vec![0.0; n];
        for f in qp.objective.factors() {
            let a = f.matrix();
            let cols: Vec<usize> = f
                .keys()
                .iter()
                .enumerate()
                .flat_map(|(i, k)| (0..f.block_dim(i)).map(move |c| (i, c, *k)))
                .map(|(_, c, k)| layout.columns[&k].0 + c)
                .collect();
            for (la, &ga) in cols.iter().enumerate() {
                let mut qa = 0.0;
                for r in 0..f.rows() {
                    qa += a[(r, la)] * f.rhs()[r];
                }
                q[ga] -= 2.0 * qa;
                for (lb, &gb) in cols.iter().enumerate() {
                    if ga > gb {
                        continue;
                    }
                    let mut s = 0.0;
                    for r in 0..f.rows() {
                        s += a[(r, la)] * a[(r, lb)];
                    }
                    *p_entries.entry((gb, ga)).or_insert(0.0) += 2.0 * s;
                }
            }
        }
        let mut colptr = vec![0usize; n + 1];
        let mut rowval = Vec::with_capacity(p_entries.len());
        let mut nzval = Vec::with_capacity(p_entries.len());
        for (&(col, row), &v) in &p_entries {
            colptr[col + 1] += 1;
            rowval.push(row);
            nzval.push(v);
        }
        for c in 0..n {
            colptr[c + 1] += colptr[c];
        }
        let p = CscMatrix::new(n, n, colptr, rowval, nzval);
        let (mut rows, mut cols, mut vals, mut b) = (vec![], vec![], vec![], vec![]);
        let mut row = 0;
        for c in &qp.constraints {
            for (i, k) in c.keys().iter().enumerate() {
                let (o, _) = layout.columns[k];
                let blk = c.block(i);
                for col in 0..blk.ncols() {
                    for r in 0..blk.nrows() {
                        if blk[(r, col)] != 0.0 {
                            rows.push(row + r);
                            cols.push(o + col);
                            vals.push(blk[(r, col)]);
                        }
                    }
                }
            }
            b.extend_from_slice(c.rhs());
            row += c.rows();
        }
        let a = CscMatrix::new_from_triplets(row, n, rows, cols, vals);
        let cones: Vec<SupportedConeT<f64>> = if row > 0 { vec![ZeroConeT(row)] } else { vec![] };
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .tol_gap_abs(self.tolerance)
            .tol_gap_rel(self.tolerance)
            .tol_feas(self.tolerance)
            .max_iter(200)
            .build()
            .map_err(|e| SqpError::ClarabelSetup(format!("{e:?}")))?;
        let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
            .map_err(|e| SqpError::ClarabelSetup(format!("{e:?}")))?;
        solver.solve();
        let sol = &solver.solution;
        match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                let near = qp
                    .constraints
                    .first()
                    .and_then(|c| c.keys().first().copied())
                    .unwrap_or(Key::symbol('?', 0));
                return Err(SqpError::Infeasible { near });
            }
            other => return Err(SqpError::ClarabelStatus(format!("{other:?}"))),
        }
        if sol.x.iter().chain(sol.z.iter()).any(|v| !v.is_finite()) {
            return Err(SqpError::NonFinite { what: "Clarabel's solution".into() });
        }
        let step = layout.columns.iter().map(|(k, &(o, d))| (*k, sol.x[o..o + d].to_vec())).collect();
        let mut multipliers = Vec::with_capacity(qp.constraints.len());
        let mut r0 = 0;
        for c in &qp.constraints {
            multipliers.push(sol.z[r0..r0 + c.rows()].to_vec());
            r0 += c.rows();
        }
        Ok(QpSolution { step, multipliers })
    }
}

/// A dense KKT solve `[2AᵀA Cᵀ; C 0] [d; λ] = [2Aᵀb; e]` by LU with full pivoting.
#[derive(Debug, Default)]
pub struct DenseKkt;

impl QpSolver for DenseKkt {
    fn solve(&mut self, qp: &QpProblem) -> Result<QpSolution> {
        let layout = qp.layout()?;
        let order: Vec<Key> = layout.columns.keys().copied().collect();
        let n = layout.n;
        let (a, b) = if qp.objective.is_empty() {
            (Mat::zeros(0, n), vec![])
        } else {
            let mut obj = qp.objective.clone();
            for (k, &(_, d)) in &layout.columns {
                obj.add(JacobianFactor::from_matrix(&[(*k, d)], Mat::zeros(0, d), vec![], vec![])?);
            }
            let (a, b, _) = obj.to_dense(&order)?;
            (a, b)
        };
        let mut cons = GaussianFactorGraph::new();
        for c in &qp.constraints {
            cons.add(c.clone());
        }
        for (k, &(_, d)) in &layout.columns {
            cons.add(JacobianFactor::from_matrix(&[(*k, d)], Mat::zeros(0, d), vec![], vec![])?);
        }
        let (c, e, _) = cons.to_dense(&order)?;
        let p = c.nrows();
        let mut kkt = Mat::<f64>::zeros(n + p, n + p);
        let mut rhs = Col::<f64>::zeros(n + p);
        let ata = a.transpose() * &a;
        let bc = Col::from_fn(b.len(), |i| b[i]);
        let atb = a.transpose() * &bc;
        for i in 0..n {
            for j in 0..n {
                kkt[(i, j)] = 2.0 * ata[(i, j)];
            }
            for j in 0..p {
                kkt[(i, n + j)] = c[(j, i)];
                kkt[(n + j, i)] = c[(j, i)];
            }
            rhs[i] = 2.0 * atb[i];
        }
        for j in 0..p {
            rhs[n + j] = e[j];
        }
        let sol: Col<f64> = kkt.full_piv_lu().solve(&rhs);
        let residual = (&kkt * &sol - &rhs).norm_max();
        let scale = rhs.norm_max().max(1.0);
        if sol.iter().any(|v| !v.is_finite()) || residual > 1e-8 * scale {
            return Err(SqpError::SingularKkt);
        }
        let step =
            layout.columns.iter().map(|(k, &(o, d))| (*k, (o..o + d).map(|i| sol[i]).collect())).collect();
        let mut multipliers = Vec::new();
        let mut r0 = n;
        for cf in &qp.constraints {
            multipliers.push((r0..r0 + cf.rows()).map(|i| sol[i]).collect());
            r0 += cf.rows();
        }
        Ok(QpSolution { step, multipliers })
    }
}
