//! The global module by substitution: the frame constraints substituted into the map factors
//! and the unconstrained problem solved by Levenberg-Marquardt.

use super::global_graph::origin_key;
use super::map::{ContributedMap, SharedVariable};
use super::merge_result::{CopyTest, Marginals, MergeReport, MergeResult};
use super::options::MergeOptions;
use super::plan::MergePlan;
use crate::error::Result;
use crate::format::{GlobalMap, SharedFile};
use crate::geometry::{Point2, Pose2, frame_transform, perp};
use crate::graph::landmark_key;
use crate::graph::{SolutionCovariances, solution_covariances};
use factorgraph::{
    Factor, Key, LevenbergMarquardt, LinearSolverKind, LmParams, NonlinearFactorGraph, Values, Workspace,
};
use nalgebra::{DMatrix, DVector, Matrix2, Vector2};
use std::collections::BTreeSet;

/// A factor of a contributed map with its frame constraints substituted:
/// `‖R (δ) − d‖²` where a landmark column's `δ` is `T ⊕ l − s*` (the global landmark `l` seen
/// in the robot's frame through its base frame `T`) and a keyframe column's is `x ⊖ x*`. This is
/// the formulation of GTSAM's reference solutions: constraints eliminated by substitution, an
/// unconstrained problem. Its Jacobians are the derivatives of that residual, where
/// [`LinearizedFactor`] keeps `R` for a keyframe wherever it moves: the same stationary points
/// (`x ↦ x ⊖ x*` is a local diffeomorphism), but a Gauss-Newton step with `R` alone converges
/// only linearly, at the rate of the keyframes' turn since `x*`.
struct SubstitutedMapFactor {
    /// `[T, …]` when the factor has a landmark column, then one key per column block.
    keys: Vec<Key>,
    blocks: Vec<SubstitutedBlock>,
    r: DMatrix<f64>,
    d: DVector<f64>,
    noise: factorgraph::NoiseModel,
}

impl SubstitutedMapFactor {
    fn new(keys: Vec<Key>, blocks: Vec<SubstitutedBlock>, r: DMatrix<f64>, d: DVector<f64>) -> Result<Self> {
        let noise = factorgraph::NoiseModel::unit(r.nrows().max(1))?;
        Ok(SubstitutedMapFactor { keys, blocks, r, d, noise })
    }
}

enum SubstitutedBlock {
    /// A copy tied to its global landmark: `T ⊕ l − s*`.
    Landmark(Point2),
    /// A keyframe: `x ⊖ x*`.
    Pose(Pose2),
    /// A copy released from its global landmark (a wrong association): its own variable in the
    /// robot's frame, `l^r − s*`.
    Released(Point2),
}

impl SubstitutedBlock {
    fn dim(&self) -> usize {
        match self {
            SubstitutedBlock::Landmark(_) | SubstitutedBlock::Released(_) => 2,
            SubstitutedBlock::Pose(_) => 3,
        }
    }
}

impl Factor for SubstitutedMapFactor {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn noise_model(&self) -> &factorgraph::NoiseModel {
        &self.noise
    }
    fn evaluate(&self, values: &Values, jacobians: bool) -> factorgraph::Result<factorgraph::Evaluation> {
        let mut out = factorgraph::Evaluation { residual: DVector::zeros(0), jacobians: Vec::new() };
        self.evaluate_into(values, jacobians, &mut out)?;
        Ok(out)
    }
    /// `R δ − d` and its Jacobians into `out`'s storage, column block by column block: a merge
    /// relinearises every map factor each iteration, and its shapes do not change.
    fn evaluate_into(
        &self,
        values: &Values,
        jacobians: bool,
        out: &mut factorgraph::Evaluation,
    ) -> factorgraph::Result<()> {
        let has_base = self.keys.len() > self.blocks.len();
        let t = if has_base { Some(*values.get::<Pose2>(self.keys[0])?) } else { None };
        let rows = self.r.nrows();
        let residual = &mut out.residual;
        if residual.len() != rows {
            *residual = DVector::zeros(rows);
        }
        residual.copy_from(&self.d);
        residual.neg_mut();
        let jacobian_count = if jacobians { self.keys.len() } else { 0 };
        out.jacobians.truncate(jacobian_count);
        let first = usize::from(has_base);
        if jacobians {
            let widths =
                has_base.then_some(3).into_iter().chain(self.blocks.iter().map(SubstitutedBlock::dim));
            for (i, width) in widths.enumerate() {
                match out.jacobians.get_mut(i) {
                    Some(j) if j.shape() == (rows, width) => {}
                    Some(j) => *j = DMatrix::zeros(rows, width),
                    None => out.jacobians.push(DMatrix::zeros(rows, width)),
                }
            }
            if has_base {
                out.jacobians[0].fill(0.0);
            }
        }
        // `R`'s columns, each contiguous (column-major).
        let r = self.r.as_slice();
        let column = |c: usize| &r[c * rows..(c + 1) * rows];
        // One rotation for every landmark column: `∂(T ⊕ l)/∂l = R_T` and
        // `∂(T ⊕ l)/∂T = [R_T, R_T perp(l)]`, so the base frame's Jacobian is the landmarks'
        // summed, and their third column weighted by `perp(l)`.
        let base = t.map(|t| (t, t.rotation()));
        let mut col = 0;
        for (b, (block, key)) in self.blocks.iter().zip(&self.keys[first..]).enumerate() {
            let width = block.dim();
            let mut delta = [0.0; 3];
            match (block, base) {
                (SubstitutedBlock::Landmark(e), Some((t, rot))) => {
                    let l: &Point2 = values.get(*key)?;
                    let p = t.transform_from(l);
                    delta[..2].copy_from_slice(&[p.x - e.x, p.y - e.y]);
                    if jacobians {
                        let (u, v) = (column(col), column(col + 1));
                        let q = perp(l);
                        let (base, rest) = out.jacobians.split_at_mut(1);
                        let (jt, jl) = (base[0].as_mut_slice(), rest[b].as_mut_slice());
                        let (jt01, jt2) = jt.split_at_mut(2 * rows);
                        let (jt0, jt1) = jt01.split_at_mut(rows);
                        let (jl0, jl1) = jl.split_at_mut(rows);
                        let landmark = jl0.iter_mut().zip(jl1.iter_mut());
                        let base = jt0.iter_mut().zip(jt1.iter_mut()).zip(jt2.iter_mut());
                        for ((x, y), ((l0, l1), ((t0, t1), t2))) in turned(u, v, &rot).zip(landmark.zip(base))
                        {
                            *l0 = x;
                            *l1 = y;
                            *t0 += x;
                            *t1 += y;
                            *t2 += x * q.x + y * q.y;
                        }
                    }
                }
                (SubstitutedBlock::Released(e), _) => {
                    let l: &Point2 = values.get(*key)?;
                    delta[..2].copy_from_slice(&[l.x - e.x, l.y - e.y]);
                    if jacobians {
                        out.jacobians[first + b]
                            .as_mut_slice()
                            .copy_from_slice(&r[col * rows..(col + 2) * rows]);
                    }
                }
                (SubstitutedBlock::Pose(e), _) => {
                    let x: &Pose2 = values.get(*key)?;
                    let a = e.between(x);
                    delta.copy_from_slice(&a.coords());
                    if jacobians {
                        // `e⁻¹ (x ∘ ε)` moves by `R(θ_a) ε_t` and `ε_θ`, `a = e⁻¹ x`.
                        let rot = a.rotation();
                        let (u, v) = (column(col), column(col + 1));
                        let j = out.jacobians[first + b].as_mut_slice();
                        let (j01, j2) = j.split_at_mut(2 * rows);
                        let (j0, j1) = j01.split_at_mut(rows);
                        for ((x, y), (j0, j1)) in turned(u, v, &rot).zip(j0.iter_mut().zip(j1.iter_mut())) {
                            *j0 = x;
                            *j1 = y;
                        }
                        j2.copy_from_slice(column(col + 2));
                    }
                }
                (SubstitutedBlock::Landmark(_), None) => unreachable!("a landmark block implies a base key"),
            }
            for (c, dv) in delta[..width].iter().enumerate() {
                for (ri, ci) in out.residual.iter_mut().zip(column(col + c)) {
                    *ri += dv * ci;
                }
            }
            col += width;
        }
        Ok(())
    }
}

/// The rows of `[u v] rot`: two columns of a map factor's `R` turned by a 2 x 2 rotation, the
/// derivative of a landmark's or a keyframe's `δ` (see [`SubstitutedMapFactor`]).
fn turned<'a>(u: &'a [f64], v: &'a [f64], rot: &Matrix2<f64>) -> impl Iterator<Item = (f64, f64)> + 'a {
    let (r00, r10, r01, r11) = (rot[(0, 0)], rot[(1, 0)], rot[(0, 1)], rot[(1, 1)]);
    u.iter().zip(v).map(move |(a, b)| (a * r00 + b * r10, a * r01 + b * r11))
}

/// A sighting with its frame constraint substituted: the measurement factor from the robot's
/// origin pose (held) to `T ⊕ l`, the global landmark seen in the robot's frame, over `[T, l]`.
struct SubstitutedSighting {
    keys: [Key; 2],
    inner: Box<dyn Factor>,
    origin: (Key, Pose2),
    copy: Key,
}

impl Factor for SubstitutedSighting {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn noise_model(&self) -> &factorgraph::NoiseModel {
        self.inner.noise_model()
    }
    fn evaluate(&self, values: &Values, jacobians: bool) -> factorgraph::Result<factorgraph::Evaluation> {
        let t: &Pose2 = values.get(self.keys[0])?;
        let l: &Point2 = values.get(self.keys[1])?;
        let (local, dt, dl) = frame_transform(t, l);
        let mut inner_values = Values::new();
        inner_values.insert(self.origin.0, self.origin.1);
        inner_values.insert(self.copy, local);
        let e = self.inner.evaluate(&inner_values, jacobians)?;
        let jacobians = if jacobians {
            // The inner factor's keys are [origin, copy]; the copy is T ⊕ l.
            let j = &e.jacobians[1];
            let dt = DMatrix::from_column_slice(2, 3, dt.as_slice());
            let dl = DMatrix::from_column_slice(2, 2, dl.as_slice());
            vec![j * dt, j * dl]
        } else {
            vec![]
        };
        Ok(factorgraph::Evaluation { residual: e.residual, jacobians })
    }
}

/// The global module by substitution instead of SQP: each factor of a contributed map becomes
/// `‖R δ − d‖²` with its landmark columns `T^r ⊕ l − s*` (see `SubstitutedMapFactor`) and its
/// keyframe columns as they are, and the unconstrained problem over base frames, landmarks and
/// keyframes is solved by Levenberg-Marquardt (sparse Cholesky), then Gauss-Newton to a step
/// below `polish_step_tol`. The same optimum as [`merge`](super::merge) (a cross-check), without the copies and
/// constraints: on sparse maps of long runs it is the faster merge. It is also the formulation of
/// GTSAM's reference solutions.
///
/// [`super::merge`] calls it for [`MergeMethod::Substitution`](super::MergeMethod::Substitution);
/// association rejection runs its trial merges through it too.
///
/// # Errors
/// As [`super::merge`]; the optimiser's errors.
pub fn merge_by_substitution(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    polish_step_tol: f64,
) -> Result<MergeResult> {
    merge_by_substitution_in(maps, shared, options, polish_step_tol, &mut Workspace::new())
}

/// [`merge_by_substitution`], keeping the linear back end's symbolic work in `workspace` for the
/// next solve of the same structure (the feedback rounds' steps): the same bits as a fresh
/// merge's.
///
/// # Errors
/// As [`merge_by_substitution`].
pub(super) fn merge_by_substitution_in(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    polish_step_tol: f64,
    workspace: &mut Workspace,
) -> Result<MergeResult> {
    let none = BTreeSet::new();
    Ok(solve_substituted(maps, shared, options, (&none, None), (polish_step_tol, Start::Cold), workspace)?.0)
}

/// [`merge_by_substitution`] started from `previous`, a merge of earlier versions of (some of)
/// these maps ([`super::merge_after`]).
///
/// # Errors
/// As [`merge_by_substitution`].
pub(super) fn merge_by_substitution_after(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    polish_step_tol: f64,
    previous: &MergeResult,
) -> Result<MergeResult> {
    let none = BTreeSet::new();
    let start = (polish_step_tol, Start::Merge(previous));
    Ok(solve_substituted(maps, shared, options, (&none, None), start, &mut Workspace::new())?.0)
}

/// [`merge_by_substitution`] with the copies in `released` not tied to their global landmark,
/// and with `test` (the maps' marginals) the statistic of every kept copy: a trial merge of
/// association rejection.
///
/// # Errors
/// As [`merge_by_substitution`].
pub(super) fn merge_by_substitution_releasing(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    released: &BTreeSet<(String, u64)>,
    test: Option<&Marginals>,
    polish_step_tol: f64,
) -> Result<(MergeResult, Vec<CopyTest>)> {
    solve_substituted(
        maps,
        shared,
        options,
        (released, test),
        (polish_step_tol, Start::Cold),
        &mut Workspace::new(),
    )
}

/// [`super::merge_step`] by substitution: one full Gauss-Newton step of the substituted problem
/// from the global map `from`. When every map was re-condensed at `from` (so each copy is
/// `T^r ⊕ l_j` there), it is, to first order, the SQP step with the frame constraints linearised
/// and eliminated (the centred frame of the base frames changes it at second order), so rounds of
/// it converge to the same fixed point.
///
/// # Errors
/// As [`super::merge_step`].
/// The step's linear back end keeps its symbolic work in `workspace` for the next round's step.
pub(super) fn step_by_substitution(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    from: &GlobalMap,
    released: &BTreeSet<(String, u64)>,
    workspace: &mut Workspace,
) -> Result<MergeResult> {
    let start = std::time::Instant::now();
    let SubstitutedProblem { plan, graph, mut values, fixed, .. } =
        SubstitutedProblem::new(maps, shared, options, released)?;
    plan.insert_start(&mut values, from)?;
    let step = LmParams {
        relative_error_tol: 0.0,
        absolute_error_tol: 0.0,
        step_tol: 0.0,
        max_iterations: 1,
        ..LmParams::tight().with_linear_solver(LinearSolverKind::SparseCholesky)
    };
    let report = factorgraph::GaussNewton::new(step).optimize_in(&graph, values, &fixed, workspace)?;
    substituted_result(&plan, report, start, Some((&graph, &fixed, options)))
}

/// The substituted problem of some maps: its graph, starting values and fixed keys, and which
/// robot each factor comes from.
struct SubstitutedProblem<'a> {
    plan: MergePlan<'a>,
    graph: NonlinearFactorGraph,
    values: Values,
    fixed: BTreeSet<Key>,
    /// Per factor of `graph`, the robot (index into `plan.robots`) whose map it comes from;
    /// `None` for `shared.g2o`.
    owner: Vec<Option<usize>>,
}

/// Where the merge by substitution starts.
#[derive(Clone, Copy)]
pub(super) enum Start<'a> {
    /// Where the maps place everything (base frames by alignment).
    Cold,
    /// A solution of these maps with fewer copies released, wherever it has the variable.
    Values(&'a Values),
    /// A merge of earlier versions of (some of) these maps: its base frames and landmarks, and
    /// its keyframes if it merged the same robots.
    Merge(&'a MergeResult),
}

impl<'a> SubstitutedProblem<'a> {
    /// The substituted graph of `maps` with the copies in `released` on their own variables.
    fn new(
        maps: &'a [ContributedMap],
        shared: Option<&SharedFile>,
        options: &MergeOptions,
        released: &BTreeSet<(String, u64)>,
    ) -> Result<Self> {
        let plan = MergePlan::new(maps, shared, options)?.centered();
        let (robots, frames) = (&plan.robots, &plan.frames);
        let mut graph = NonlinearFactorGraph::new();
        let mut owner = Vec::new();
        let mut values = Values::new();
        let mut fixed = BTreeSet::new();
        for f in plan.shared_factors(shared)? {
            graph.add_boxed(f);
            owner.push(None);
        }
        for &r in &frames.order {
            let m = robots[r].at_estimates()?;
            let m = m.as_ref();
            let (label, t_key) = plan.insert_base(r, &mut values, &mut fixed)?;
            if let (Some(x), Some(origin)) = (origin_key(m, label)?, m.origin_pose()) {
                // A released sighting alone determines its own copy: it adds nothing, and is left out.
                for sighting in
                    m.sightings.iter().filter(|s| !released.contains(&(m.robot.clone(), s.landmark())))
                {
                    let copy = Key::try_labeled('l', label, sighting.landmark())?;
                    graph.add(SubstitutedSighting {
                        keys: [t_key, landmark_key(sighting.landmark())?],
                        inner: sighting.factor(x, copy)?,
                        origin: (x, origin),
                        copy,
                    });
                    owner.push(Some(r));
                }
            }
            for f in &m.factors {
                let mut keys = Vec::with_capacity(f.variables.len() + 1);
                let mut blocks = Vec::with_capacity(f.variables.len());
                for &i in &f.variables {
                    let e = &m.estimates[i];
                    match m.variables[i] {
                        SharedVariable::Landmark(j) if released.contains(&(m.robot.clone(), j)) => {
                            let k = Key::try_labeled('l', label, j)?;
                            let copy = Point2::new(e[0], e[1]);
                            values.insert(k, copy);
                            keys.push(k);
                            blocks.push(SubstitutedBlock::Released(copy));
                        }
                        SharedVariable::Landmark(j) => {
                            keys.push(landmark_key(j)?);
                            blocks.push(SubstitutedBlock::Landmark(Point2::new(e[0], e[1])));
                        }
                        SharedVariable::Pose(id) => {
                            let k = Key::try_labeled('x', label, id)?;
                            let x = Pose2::new(e[0], e[1], e[2]);
                            values.insert(k, x);
                            keys.push(k);
                            blocks.push(SubstitutedBlock::Pose(x));
                        }
                    }
                }
                if blocks.iter().any(|b| matches!(b, SubstitutedBlock::Landmark(_))) {
                    keys.insert(0, t_key);
                }
                graph.add(SubstitutedMapFactor::new(
                    keys,
                    blocks,
                    DMatrix::from_row_slice(f.rows(), f.cols(), &f.r),
                    DVector::from_column_slice(&f.d),
                )?);
                owner.push(Some(r));
            }
        }
        plan.insert_landmarks(&mut values, &graph.keys())?;
        Ok(SubstitutedProblem { plan, graph, values, fixed, owner })
    }

    /// Starts from `start` wherever it has the variable.
    fn start_from(&mut self, start: Start<'_>) {
        match start {
            Start::Cold => {}
            Start::Values(values) => {
                for (k, v) in values.iter() {
                    if self.values.contains(k) {
                        self.values.insert_boxed(k, v.clone_boxed());
                    }
                }
            }
            Start::Merge(previous) => {
                // Without the solve anchor's base the old map's frame cannot be placed: cold.
                if self.plan.insert_start(&mut self.values, &previous.map).is_err() {
                    return;
                }
                // Keyframes are in their robot's frame, under labels numbered in name order of
                // the robots merged (placed or not): the same labels only for the same robots.
                let mut before: Vec<&String> =
                    previous.merged.iter().map(|(r, _)| r).chain(&previous.excluded).collect();
                before.sort();
                if before.iter().copied().eq(self.plan.robots.iter().map(|m| &m.robot)) {
                    for (k, v) in previous.report.values().iter() {
                        if k.chr() == 'x' && self.values.contains(k) {
                            self.values.insert_boxed(k, v.clone_boxed());
                        }
                    }
                }
            }
        }
    }
}

/// The substituted graph of `maps` with the copies in `released` on their own, solved (and
/// polished to `polish_step_tol`, if above 0) from `start_values` where given (a solution of
/// these maps with fewer copies released) wherever they have the variable, the linear back
/// end's symbolic work kept in `workspace`; with marginals, the statistic of every kept copy
/// too.
fn solve_substituted(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    (released, test): (&BTreeSet<(String, u64)>, Option<&Marginals>),
    (polish_step_tol, start_values): (f64, Start<'_>),
    workspace: &mut Workspace,
) -> Result<(MergeResult, Vec<CopyTest>)> {
    let start = std::time::Instant::now();
    let mut problem = SubstitutedProblem::new(maps, shared, options, released)?;
    problem.start_from(start_values);
    let SubstitutedProblem { plan, graph, values, fixed, .. } = problem;
    let lm = LmParams { relative_error_tol: options.relative_tol, ..LmParams::tight() }
        .with_linear_solver(LinearSolverKind::SparseCholesky);
    let mut report = LevenbergMarquardt::new(lm.clone()).optimize_in(&graph, values, &fixed, workspace)?;
    if polish_step_tol > 0.0 {
        let gn = LmParams {
            relative_error_tol: 0.0,
            absolute_error_tol: 0.0,
            step_tol: polish_step_tol,
            max_iterations: 30,
            ..lm
        };
        report = factorgraph::GaussNewton::new(gn).optimize_in(&graph, report.values, &fixed, workspace)?;
    }
    let tests = match test {
        Some(all) => plan.copy_tests(&report.values, all, released)?,
        None => Vec::new(),
    };
    // Trials (with a test) skip the covariances, as the SQP merge's do.
    let covariances = if test.is_none() { Some((&graph, &fixed, options)) } else { None };
    Ok((substituted_result(&plan, report, start, covariances)?, tests))
}

/// [`merge_by_substitution_releasing`] from `start`, the solution of the same maps with fewer
/// copies released (its variables where it has them): a trial merge of association rejection
/// that begins next to its optimum.
///
/// # Errors
/// As [`merge_by_substitution`].
pub(super) fn merge_by_substitution_from(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    (released, test): (&BTreeSet<(String, u64)>, Option<&Marginals>),
    polish_step_tol: f64,
    start: &Values,
) -> Result<(MergeResult, Vec<CopyTest>)> {
    solve_substituted(
        maps,
        shared,
        options,
        (released, test),
        (polish_step_tol, Start::Values(start)),
        &mut Workspace::new(),
    )
}

/// What the score tests of association rejection solve with: the substituted problem of `maps`
/// (the copies in `released` on their own) linearised at `at`, its normal equations `H = AᵀA`
/// loaded for one factorisation.
struct ScoreSystem<'a> {
    plan: MergePlan<'a>,
    values: Values,
    fixed: BTreeSet<Key>,
    linear: factorgraph::GaussianFactorGraph,
    /// Per robot, its linearised factors (indices into `linear`).
    of_robot: Vec<Vec<usize>>,
    normal: factorgraph::sparse::SparseNormalEquations,
    /// `Aᵀb`: its solution is the Gauss-Newton step `H⁻¹ g` (0 at an optimum).
    gradient: factorgraph::VectorValues,
}

impl<'a> ScoreSystem<'a> {
    fn new(
        maps: &'a [ContributedMap],
        shared: Option<&SharedFile>,
        options: &MergeOptions,
        released: &BTreeSet<(String, u64)>,
        at: &Values,
    ) -> Result<Self> {
        let mut problem = SubstitutedProblem::new(maps, shared, options, released)?;
        problem.start_from(Start::Values(at));
        let SubstitutedProblem { plan, graph, values, fixed, owner } = problem;
        let mut linear = factorgraph::GaussianFactorGraph::new();
        let mut of_robot: Vec<Vec<usize>> = vec![Vec::new(); plan.robots.len()];
        for (f, who) in graph.factors().iter().zip(&owner) {
            if let Some(l) = f.linearize(&values, &fixed)? {
                if let Some(r) = who {
                    of_robot[*r].push(linear.len());
                }
                linear.add(l);
            }
        }
        let mut normal = factorgraph::sparse::SparseNormalEquations::new();
        normal.load(&linear)?;
        let gradient = linear.gradient(&factorgraph::VectorValues::new()).scaled(-1.0);
        Ok(ScoreSystem { plan, values, fixed, linear, of_robot, normal, gradient })
    }
}

/// The score test of releasing each of `candidates` (robot, landmark) from the merge solved at
/// `at` (the merge's values with the copies in `released` on their own): how much the merge's
/// objective `χ²` would drop, to second order, if that copy were its own variable. Releasing a
/// copy adds a variable `u` to the rows of the robot's factors that see the landmark, with the
/// Jacobian `J_u` their rows have for the landmark; with `H = AᵀA` and `g = Aᵀb` of the
/// linearisation at `at`, the Gauss-Newton decrease grows by `vᵀ S⁻¹ v`, where
/// `S = J_uᵀJ_u − Bᵀ H⁻¹ B` (the Schur complement of the new variable, `B = AᵀJ_u`) and
/// `v = J_uᵀ b_u − Bᵀ H⁻¹ g` (`H⁻¹ g = 0` at an optimum). One factorisation of `H` serves every
/// candidate: two solves each. A candidate whose `S` is singular (the released copy would be
/// undetermined) scores 0 in those directions.
///
/// # Errors
/// As [`merge_by_substitution`]; a singular `H` (an undetermined variable).
pub(super) fn release_drops(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    released: &BTreeSet<(String, u64)>,
    at: &Values,
    candidates: &[(String, u64)],
) -> Result<Vec<f64>> {
    let ScoreSystem { plan, linear, of_robot, mut normal, gradient, .. } =
        ScoreSystem::new(maps, shared, options, released, at)?;
    let mut rhs = vec![gradient];
    // Per candidate: J_uᵀJ_u, J_uᵀ b_u and the two columns of B.
    let mut parts = Vec::with_capacity(candidates.len());
    for (robot, j) in candidates {
        let l = landmark_key(*j)?;
        let Some(r) = plan.robots.iter().position(|m| &m.robot == robot) else {
            parts.push(None);
            continue;
        };
        let mut c = Matrix2::zeros();
        let mut g = Vector2::zeros();
        let mut columns = [factorgraph::VectorValues::new(), factorgraph::VectorValues::new()];
        for &fi in &of_robot[r] {
            let f = &linear.factors()[fi];
            let Some(li) = f.keys().iter().position(|k| *k == l) else { continue };
            let ju = f.block(li);
            for a in 0..2 {
                for b in 0..2 {
                    c[(a, b)] += (0..f.rows()).map(|i| ju[(i, a)] * ju[(i, b)]).sum::<f64>();
                }
                g[a] += (0..f.rows()).map(|i| ju[(i, a)] * f.rhs()[i]).sum::<f64>();
            }
            for (bi, key) in f.keys().iter().enumerate() {
                let block = f.block(bi);
                for (a, column) in columns.iter_mut().enumerate() {
                    let add: Vec<f64> = (0..block.ncols())
                        .map(|col| (0..f.rows()).map(|i| block[(i, col)] * ju[(i, a)]).sum::<f64>())
                        .collect();
                    match column.get_mut(*key) {
                        Some(entry) => entry.iter_mut().zip(&add).for_each(|(e, x)| *e += x),
                        None => column.insert(*key, add),
                    }
                }
            }
        }
        if c == Matrix2::zeros() {
            parts.push(None);
            continue;
        }
        parts.push(Some((c, g, rhs.len())));
        rhs.extend(columns);
    }
    let solved = normal.solve_many(0.0, &rhs)?;
    let step = &solved[0];
    Ok(parts
        .iter()
        .map(|p| {
            let Some((c, g, at)) = p else { return 0.0 };
            let (b, z) = ([&rhs[*at], &rhs[*at + 1]], [&solved[*at], &solved[*at + 1]]);
            let s = c - products(b, z);
            let v = g - Vector2::new(b[0].dot(step), b[1].dot(step));
            // S is symmetric positive semi-definite: on the directions the released copy is
            // determined in.
            pseudo_inverse_form(&s, &v, 1e-9)
        })
        .collect())
}

/// The score test of tying back each of `candidates` (robot, landmark), copies in `released`,
/// in the merge solved at `at` (the merge's values with the copies in `released` on their
/// own): how much the merge's objective `χ²` would rise, to second order, if that copy alone
/// were tied to its global landmark again. Tying adds the constraint `e = T ⊕ l − u = 0`
/// (`u` the released copy); with `H = AᵀA` and `g = Aᵀb` of the linearisation at `at` and `J`
/// the constraint's Jacobian, the minimum of the Gauss-Newton model rises by
/// `vᵀ (J H⁻¹ Jᵀ)⁻¹ v`, `v = e + J H⁻¹ g`. One factorisation of `H` serves every candidate:
/// two solves each. `None` for a candidate that cannot be tied (its landmark has no tied copy
/// left, or its robot is not placed).
///
/// # Errors
/// As [`release_drops`].
pub(super) fn tie_increases(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    released: &BTreeSet<(String, u64)>,
    at: &Values,
    candidates: &[(String, u64)],
) -> Result<Vec<Option<f64>>> {
    let ScoreSystem { plan, values, fixed, mut normal, gradient, .. } =
        ScoreSystem::new(maps, shared, options, released, at)?;
    let mut rhs = vec![gradient];
    // Per candidate: e and where its two columns of Jᵀ start in `rhs`.
    let mut parts = Vec::with_capacity(candidates.len());
    for (robot, j) in candidates {
        let Some(r) = plan.robots.iter().position(|m| &m.robot == robot) else {
            parts.push(None);
            continue;
        };
        let label = MergePlan::label(r)?;
        let (t_key, l_key, u_key) =
            (super::plan::base_key(label), landmark_key(*j)?, Key::try_labeled('l', label, *j)?);
        let (Ok(t), Ok(l), Ok(u)) =
            (values.get::<Pose2>(t_key), values.get::<Point2>(l_key), values.get::<Point2>(u_key))
        else {
            parts.push(None);
            continue;
        };
        let (p, dt, dl) = frame_transform(t, l);
        let mut columns = [factorgraph::VectorValues::new(), factorgraph::VectorValues::new()];
        for (a, column) in columns.iter_mut().enumerate() {
            if !fixed.contains(&t_key) {
                column.insert(t_key, (0..3).map(|c| dt[(a, c)]).collect());
            }
            column.insert(l_key, (0..2).map(|c| dl[(a, c)]).collect());
            column.insert(u_key, (0..2).map(|c| if a == c { -1.0 } else { 0.0 }).collect());
        }
        parts.push(Some((p - u, rhs.len())));
        rhs.extend(columns);
    }
    let solved = normal.solve_many(0.0, &rhs)?;
    let step = &solved[0];
    Ok(parts
        .iter()
        .map(|part| {
            let (e, at) = part.as_ref()?;
            let (c, z) = ([&rhs[*at], &rhs[*at + 1]], [&solved[*at], &solved[*at + 1]]);
            let v = e + Vector2::new(c[0].dot(step), c[1].dot(step));
            // J H⁻¹ Jᵀ is symmetric positive semi-definite.
            Some(pseudo_inverse_form(&products(c, z), &v, 1e-12))
        })
        .collect())
}

/// `[bᵢ · zⱼ]`, the 2 x 2 products of two vectors over keys with two others.
fn products(b: [&factorgraph::VectorValues; 2], z: [&factorgraph::VectorValues; 2]) -> Matrix2<f64> {
    Matrix2::new(b[0].dot(z[0]), b[0].dot(z[1]), b[1].dot(z[0]), b[1].dot(z[1]))
}

/// `vᵀ M⁺ v` for a symmetric positive semi-definite `M`, on its directions whose eigenvalue
/// exceeds `relative` times the largest (the others count 0).
fn pseudo_inverse_form(m: &Matrix2<f64>, v: &Vector2<f64>, relative: f64) -> f64 {
    let eig = m.symmetric_eigen();
    let top = eig.eigenvalues.max().max(0.0);
    (0..2)
        .map(|i| {
            let (lambda, u) = (eig.eigenvalues[i], eig.eigenvectors.column(i));
            if lambda > relative * top && lambda > 0.0 { u.dot(v).powi(2) / lambda } else { 0.0 }
        })
        .sum()
}

/// Each landmark of `map` (the global map of `values`, `to_out` its frame) with its marginal
/// covariance from `graph` linearised at `values`; none above the options' limit.
fn covariances_at(
    plan: &MergePlan<'_>,
    graph: &NonlinearFactorGraph,
    fixed: &BTreeSet<Key>,
    options: &MergeOptions,
    map: &GlobalMap,
    to_out: &Pose2,
    values: &Values,
) -> Result<SolutionCovariances> {
    let landmark_keys: Vec<(u64, Key)> =
        map.landmarks.keys().map(|j| landmark_key(*j).map(|k| (*j, k))).collect::<Result<_>>()?;
    if landmark_keys.len() > options.covariance_limit {
        return Ok(SolutionCovariances::default());
    }
    let base_keys = plan.base_keys(values, fixed)?;
    solution_covariances(&graph.linearize(values, fixed)?, &landmark_keys, &base_keys, to_out)
}

/// The landmarks' marginal covariances of a merge by substitution of `maps` (the copies in
/// `released` on their own) at its solution `values`: what [`super::merge_step`] computes with
/// its step, for a solve that skipped them in the rounds before its last.
///
/// # Errors
/// As [`merge_by_substitution`].
pub(super) fn substituted_covariances(
    maps: &[ContributedMap],
    shared: Option<&SharedFile>,
    options: &MergeOptions,
    released: &BTreeSet<(String, u64)>,
    values: &Values,
) -> Result<SolutionCovariances> {
    let problem = SubstitutedProblem::new(maps, shared, options, released)?;
    let (map, to_out) = problem.plan.global_map(values)?;
    covariances_at(&problem.plan, &problem.graph, &problem.fixed, options, &map, &to_out, values)
}

/// The merge's result from the substituted problem's report.
/// With `covariances` (the graph, its fixed keys, the options' limit), the landmarks' marginal
/// covariances too.
fn substituted_result(
    plan: &MergePlan<'_>,
    report: factorgraph::OptimizationReport,
    start: std::time::Instant,
    covariances: Option<(&NonlinearFactorGraph, &BTreeSet<Key>, &MergeOptions)>,
) -> Result<MergeResult> {
    let (robots, frames) = (&plan.robots, &plan.frames);
    let (map, to_out) = plan.global_map(&report.values)?;
    let covariances = match covariances {
        Some((graph, fixed, options)) => {
            covariances_at(plan, graph, fixed, options, &map, &to_out, &report.values)?
        }
        None => Default::default(),
    };
    Ok(MergeResult {
        map,
        covariances: covariances.landmarks,
        base_covariances: covariances.bases,
        merged: frames.order.iter().map(|&r| (robots[r].robot.clone(), robots[r].version)).collect(),
        excluded: frames.unplaced().into_iter().map(|r| robots[r].robot.clone()).collect(),
        used_shared: plan.use_shared,
        report: MergeReport::Substitution(report),
        seconds: start.elapsed().as_secs_f64(),
        rejected: Vec::new(),
        merges: 1,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::distributed::Sighting;
    use crate::distributed::plan::base_key;
    use factorgraph::testing::assert_jacobians_match;

    /// The substituted factors' Jacobians against numerical differentiation: base frame and
    /// landmarks and keyframe away from the linearisation point, so every chain-rule term is
    /// exercised.
    #[test]
    fn substituted_factors_have_the_numerical_jacobians() {
        let (t_key, l1, l2, x) =
            (base_key(1), landmark_key(1).unwrap(), landmark_key(2).unwrap(), Key::labeled('x', 1, 5));
        let mut values = Values::new();
        values.insert(t_key, Pose2::new(0.7, -1.2, 0.9));
        values.insert(l1, Point2::new(3.0, 4.0));
        values.insert(l2, Point2::new(-2.0, 1.5));
        values.insert(x, Pose2::new(0.8, 2.1, -0.3));
        let r = DMatrix::from_fn(7, 7, |i, j| if j >= i { 1.0 + 0.1 * (i + 2 * j) as f64 } else { 0.0 });
        let f = SubstitutedMapFactor::new(
            vec![t_key, l1, l2, x],
            vec![
                SubstitutedBlock::Landmark(Point2::new(1.0, 1.0)),
                SubstitutedBlock::Landmark(Point2::new(-1.0, 0.5)),
                SubstitutedBlock::Pose(Pose2::new(0.5, 2.4, 0.2)),
            ],
            r,
            DVector::from_fn(7, |i, _| 0.1 * i as f64),
        )
        .unwrap();
        assert_jacobians_match(&f, &values, 1e-6, 1e-6);

        // Into storage of another factor's shape, then of its own at another point: the
        // same numbers as a fresh evaluation, and the error of one evaluation is the error's.
        let mut moved = values.clone();
        moved.insert(t_key, Pose2::new(0.6, -1.0, 1.1));
        moved.insert(l2, Point2::new(-2.5, 1.0));
        let mut scratch = factorgraph::Evaluation {
            residual: DVector::zeros(3),
            jacobians: vec![DMatrix::from_element(2, 2, 7.0)],
        };
        for at in [&values, &moved] {
            f.evaluate_into(at, true, &mut scratch).unwrap();
            assert_eq!(scratch, f.evaluate(at, true).unwrap());
            let mut linear = f.linearize(&values, &BTreeSet::new()).unwrap().unwrap();
            let (kept, error) =
                f.linearize_with_error_into(at, &BTreeSet::new(), &mut scratch, &mut linear).unwrap();
            assert!(kept);
            assert_eq!(error, f.error(at).unwrap());
            assert_eq!(Some(linear), f.linearize(at, &BTreeSet::new()).unwrap());
        }
        let copy = Key::labeled('l', 1, 1);
        let origin = (Key::labeled('x', 1, 0), Pose2::new(0.2, 0.1, 0.3));
        for sighting in [
            Sighting::BearingRange {
                landmark: 1,
                bearing: 0.4,
                range: 5.0,
                bearing_sigma: 0.02,
                range_sigma: 0.1,
            },
            Sighting::PointInPose { landmark: 1, z: [3.0, 1.0], information: [100.0, 10.0, 50.0] },
        ] {
            let f = SubstitutedSighting {
                keys: [t_key, l1],
                inner: sighting.factor(origin.0, copy).unwrap(),
                origin,
                copy,
            };
            assert_jacobians_match(&f, &values, 1e-6, 1e-6);
        }
    }
}
