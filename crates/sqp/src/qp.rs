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
}

impl QpBackend {
    /// A solver of this kind.
    pub fn solver(self) -> Box<dyn QpSolver> {
        match self {
            QpBackend::DirectElimination => Box::new(DirectElimination::default()),
            QpBackend::Clarabel => Box::new(ClarabelQp::default()),
            QpBackend::DenseKkt => Box::new(DenseKkt),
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
