//! One elimination step on the normal equations: the frontal variables out of the information
//! `[A b]ᵀ[A b]` of the factors that touch them, by a Cholesky factorisation whose separator
//! columns, factored on, give the new factor's square root.
//!
//! The information of a step's factors is the sum of each factor's own (a few rows over a few
//! columns each, or one upper-trapezoidal factor of an earlier step), where the QR of
//! [`super::front`] stacks every row into one dense system and reduces all of it. The sum,
//! scaled to a unit diagonal, is factored whole by faer's blocked Cholesky; a separator column
//! whose pivot is negligible gets no row. On the supernodes of a robot's trajectory (8 poses and
//! some 25 landmarks a step, 200 rows over 72 columns) this is a fraction of the QR's
//! arithmetic. It squares the step's condition number, as the sparse Cholesky of
//! Levenberg-Marquardt does.

use super::front::FrontWorkspace;
use crate::Result;
use crate::linear::{GaussianConditional, JacobianFactor};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{
    LltParams, LltRegularization, cholesky_in_place, cholesky_in_place_scratch,
};
use faer::linalg::matmul::triangular::{self, BlockStructure};
use faer::linalg::triangular_solve::solve_lower_triangular_in_place;
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::{Accum, Auto, Mat, MatMut, Par};

/// A frontal pivot below this fraction of its column's norm is not resolved by the normal
/// equations, whose round-off reaches `√ε ≈ 1.5e-8` of it: the step is left to the QR, which
/// tells a small pivot from a rank deficiency down to 1e-10.
const RESOLVED_PIVOT: f64 = 1e-6;

/// A separator column whose squared pivot is at most this fraction of its information has no
/// information of its own left (it is determined by the columns before it, or by nothing yet):
/// it gets no row in the new factor. The pivot of a column without information is round-off of
/// a few ulps of its diagonal; one this small that is real carries a relative 3e-7 of the
/// column's square root, whose information is 1e-13 of it.
const NEGLIGIBLE_PIVOT: f64 = 1e-13;

/// The pivot that replaces a negligible one: its column's entries become negligible too, so that
/// the column no longer enters the columns after it.
const DROPPED: f64 = 1e150;

/// The normal equations of a step, kept from step to step.
#[derive(Default)]
pub(super) struct NormalBuffers {
    /// `[A b]ᵀ[A b]`, column-major, of which the lower triangle is used.
    gram: Vec<f64>,
    /// Each column of the factor being added: its place in the step, and its rows up to its
    /// last nonzero.
    place: Vec<usize>,
    extent: Vec<usize>,
    /// The separator columns that keep a row in the new factor.
    pivots: Vec<usize>,
    /// Each column's norm (1 for a zero one), by which the system is scaled to a unit diagonal.
    scale: Vec<f64>,
    /// faer's scratch space for the factorisation, with its size in bytes.
    buffer: Option<(MemBuffer, usize)>,
}

/// [`super::front::eliminate_front`] for a step without hard rows, by Cholesky on its normal
/// equations (see the module): the conditional `R x_f + S x_s = d` with a positive diagonal, and
/// the new factor, whose rows are upper trapezoidal in the separator's order, one for each
/// separator column with information of its own left. `None` when a frontal pivot is too small
/// for the normal equations to resolve ([`RESOLVED_PIVOT`]): the step is then the QR's.
pub(super) fn eliminate_normal(
    ws: &mut FrontWorkspace,
    factors: &[&JacobianFactor],
    num_frontals: usize,
    nf: usize,
    ns: usize,
    damping: f64,
) -> Result<Option<(GaussianConditional, Option<JacobianFactor>)>> {
    let n = nf + ns;
    let dim = n + 1;
    let NormalBuffers { gram: g, place, extent, pivots, scale, buffer } = &mut ws.normal;
    g.clear();
    g.resize(dim * dim, 0.0);
    // Entry (row, column) of the lower triangle.
    let at = |row: usize, col: usize| col * dim + row;
    for f in factors {
        place.clear();
        extent.clear();
        for (i, k) in f.keys().iter().enumerate() {
            let c0 = ws.col_of[k];
            place.extend(c0..c0 + f.block_dim(i));
        }
        // Each column's rows up to its last nonzero: a factor of an earlier step is upper
        // trapezoidal, and its columns' products need only the rows above the diagonal.
        extent.extend((0..place.len()).map(|p| {
            let column = f.column(p);
            column.iter().rposition(|v| *v != 0.0).map_or(0, |r| r + 1)
        }));
        let b = f.rhs();
        for (p, &gp) in place.iter().enumerate() {
            let column = f.column(p);
            for (q, &gq) in place[..=p].iter().enumerate() {
                let rows = extent[p].min(extent[q]);
                g[at(gp.max(gq), gp.min(gq))] += dot(&column[..rows], &f.column(q)[..rows]);
            }
            g[at(n, gp)] += dot(&column[..extent[p]], &b[..extent[p]]);
        }
        g[at(n, n)] += dot(b, b);
    }
    for j in 0..nf {
        g[at(j, j)] += damping;
    }
    let bb = g[at(n, n)];
    // Scaled to a unit diagonal (a column without information keeps a zero one), factored by
    // faer's blocked Cholesky; a pivot at most NEGLIGIBLE_PIVOT of its diagonal becomes
    // DROPPED, which takes its column out of the rest: its variable has no information of its
    // own left.
    scale.clear();
    scale.extend((0..dim).map(|c| g[at(c, c)].max(0.0).sqrt()).map(|d| if d > 0.0 { d } else { 1.0 }));
    for (c, column) in g.chunks_exact_mut(dim).enumerate() {
        for (r, v) in column.iter_mut().enumerate().skip(c) {
            *v /= scale[r] * scale[c];
        }
    }
    let need = cholesky_in_place_scratch::<f64>(dim, Par::Seq, Default::default());
    let (mut stack_buffer, bytes) = match buffer.take() {
        Some((b, bytes)) if bytes >= need.size_bytes() => (b, bytes),
        _ => (MemBuffer::new(need), need.size_bytes()),
    };
    let factored = factor_scaled(g, dim, nf, MemStack::new(&mut stack_buffer));
    *buffer = Some((stack_buffer, bytes));
    if !factored {
        return Ok(None);
    }
    // The columns whose pivot was kept: faer leaves a dropped one's (at most NEGLIGIBLE_PIVOT,
    // before the square root) in place of the diagonal, a kept one has its square root.
    pivots.clear();
    pivots.extend((nf..n).filter(|&c| g[at(c, c)] > NEGLIGIBLE_PIVOT.sqrt() / 2.0));
    // Back to the unscaled factor: row r of L times its scale.
    for (c, column) in g.chunks_exact_mut(dim).enumerate() {
        for (r, v) in column.iter_mut().enumerate().skip(c) {
            *v *= scale[r];
        }
    }
    // What the step leaves out: the least-squares residual, `bᵀb` less the right-hand sides kept.
    let kept: f64 = (0..nf).chain(pivots.iter().copied()).map(|c| g[at(n, c)].powi(2)).sum();
    ws.discarded = Some((bb - kept).max(0.0));
    let separators = ws.columns[num_frontals..].to_vec();
    let conditional = GaussianConditional {
        frontals: ws.columns[..num_frontals].to_vec(),
        separators: separators.clone(),
        r: Mat::from_fn(nf, nf, |i, c| if c >= i { g[at(c, i)] } else { 0.0 }),
        s: Mat::from_fn(nf, ns, |i, c| g[at(nf + c, i)]),
        d: (0..nf).map(|i| g[at(n, i)]).collect(),
        hard: vec![false; nf],
    };
    if pivots.is_empty() || ns == 0 {
        return Ok(Some((conditional, None)));
    }
    let rows = pivots.len();
    let mut a = vec![0.0; rows * ns];
    for (c, column) in a.chunks_exact_mut(rows).enumerate() {
        for (row, &p) in pivots.iter().enumerate().take_while(|(_, p)| **p <= nf + c) {
            column[row] = g[at(nf + c, p)];
        }
    }
    let b = pivots.iter().map(|&p| g[at(n, p)]).collect();
    Ok(Some((conditional, Some(JacobianFactor::from_column_major(&separators, a, b)?))))
}

/// Factors `g` (`dim` x `dim`, column-major, scaled to a unit diagonal) in place: its `nf`
/// frontal columns by faer's blocked Cholesky, the rest taken out of the others by a blocked
/// triangular solve and product, and the rest factored on by faer's unblocked Cholesky, in which
/// a pivot at most [`NEGLIGIBLE_PIVOT`] becomes [`DROPPED`] (its blocked path would solve the
/// rows below with the small pivot itself). Whether every frontal pivot (against its column's
/// norm, 1) is above [`RESOLVED_PIVOT`] and the factorisation went through.
fn factor_scaled(g: &mut [f64], dim: usize, nf: usize, stack: &mut MemStack) -> bool {
    let m = MatMut::from_column_major_slice_mut(g, dim, dim);
    let (mut frontal, _, mut below, mut rest) = m.split_at_mut(nf, nf);
    let plain = LltRegularization::default();
    if cholesky_in_place(frontal.rb_mut(), plain, Par::Seq, stack, Default::default()).is_err()
        || (0..nf).any(|j| frontal[(j, j)].is_nan() || frontal[(j, j)] <= RESOLVED_PIVOT)
    {
        return false;
    }
    solve_lower_triangular_in_place(frontal.rb(), below.rb_mut().transpose_mut(), Par::Seq);
    triangular::matmul(
        rest.rb_mut(),
        BlockStructure::TriangularLower,
        Accum::Add,
        below.rb(),
        BlockStructure::Rectangular,
        below.rb().transpose(),
        BlockStructure::Rectangular,
        -1.0,
        Par::Seq,
    );
    let mut unblocked = <LltParams as Auto<f64>>::auto();
    unblocked.recursion_threshold = usize::MAX;
    let dropping = LltRegularization {
        dynamic_regularization_delta: DROPPED,
        dynamic_regularization_epsilon: NEGLIGIBLE_PIVOT,
    };
    cholesky_in_place(rest, dropping, Par::Seq, stack, unblocked.into()).is_ok()
}

/// `aᵀb`, in four running sums (one for each place modulo 4), which the compiler keeps in
/// vector registers; the same order of additions on every run.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut sums = [0.0; 4];
    let (a4, b4) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = a4.remainder().iter().zip(b4.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in a4.zip(b4) {
        for l in 0..4 {
            sums[l] += x[l] * y[l];
        }
    }
    (sums[0] + sums[1]) + (sums[2] + sums[3]) + tail
}
