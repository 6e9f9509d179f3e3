//! Settings of the local module, the global module and a whole distributed solve; the only
//! place their defaults live.

use super::keyframes::Keyframes;
use super::keyframes::Partition;
use super::relinearise::Relinearise;
use crate::error::{Result, Slam2dError};
#[cfg(doc)]
use crate::format::GlobalMap;
use crate::graph::FactorOptions;
use crate::incremental::Initialisation;
use factorgraph::{LinearSolverKind, LmParams};
use sqp::{QpBackend, SqpParams};

/// Settings of the local module.
#[derive(Debug, Clone, PartialEq)]
pub struct LocalOptions {
    /// Levenberg-Marquardt for the robot's own graph (default: tight tolerances, sparse Cholesky).
    pub lm: LmParams,
    /// What to share besides landmarks.
    pub partition: Partition,
    /// Robust kernels on observations.
    pub factors: FactorOptions,
    /// How the robot's estimate is initialised (default: from the file).
    pub init: Initialisation,
    /// Relinearise with thresholds ([`condense_after`](super::condense_after), sparse maps): a segment's factor stays as
    /// it was in the robot's previous condensation while the segment keeps its shape within these
    /// (default `None`: every condensation is linearised at the optimum, the paper's method).
    pub relinearise: Option<Relinearise>,
    /// Segments held back, newest first (needs keyframes; default 0): with 1, a map covers the
    /// measurements up to the robot's last keyframe only, so that a segment travels once it is
    /// complete rather than again at every version while it grows; with 2, up to the keyframe
    /// before, so that a segment travels once the robot has moved on past it (most of its
    /// landmarks are then as well known as they will be), and so on. The map is linearised at
    /// the optimum of all the robot's data. The keyframes the previous version published stay;
    /// those of the segments held back are cut anew, but a version never covers less than the
    /// one before. Where [`Keyframes::Auto`] keeps the map dense (it is smaller so), there are
    /// no segments and nothing is held back.
    pub held_segments: usize,
    /// Start the optimiser from the previous condensation's optimum
    /// ([`condense_after`](super::condense_after)), the new part of the trajectory hung off it by
    /// dead reckoning, instead of from the robot's initial estimate: long runs condense about
    /// twice as fast. Off by default: a condensation then depends on its data alone, so an
    /// asynchronous run ends with the offline solve's maps to round-off; on, they agree to the
    /// optimiser's stop. Either way, when the previous condensation's
    /// [`Fit`](crate::graph::Fit) does not admit the optimum reached (a wrong basin), the other
    /// start is solved too and the lower error kept
    /// ([`Condensation::retried`](super::Condensation::retried)), unless
    /// [`LocalOptions::retry`] is off.
    pub warm_start: bool,
    /// Solve the other start too when the previous condensation's fit does not admit the
    /// optimum reached, and a first condensation from the incremental start too when its fit
    /// says dead reckoning left it in a wrong basin (default true). Off, a condensation is solved from its one start, as the
    /// offline solve is: an asynchronous run makes its last version so, because which start wins
    /// depends on the versions before it, and those on the run's timing.
    pub retry: bool,
    /// In feedback rounds ([`recondense`](super::recondense)), a segment keeps its previous
    /// factor while its linearisation point holds within these
    /// ([`Relinearise::holds`]); `None` (the default here, and the paper's): every factor is
    /// linearised anew each round. A factor kept at a point `ε` from the final one moves the
    /// fixed point by about `ε²` times the measurements' curvature, and it travels again as
    /// nothing (a delta repeats it), so late rounds, which move the map by micrometres, send
    /// almost nothing. With [`LocalOptions::keep_information`] (the asynchronous defaults) the
    /// kept factor's Hessian is off by up to a few per cent, and so is its gradient after the
    /// move: the rounds then wobble at about 1e-8 m, so the defaults leave this off;
    /// [`FEEDBACK_KEEP`] is a choice of thresholds.
    pub feedback_keep: Option<Relinearise>,
    /// A segment linearised anew (in a new version, or in a feedback round) whose shape changed
    /// by less than these since its previous factor's information was computed keeps that
    /// square-root information `R`, with the right-hand side that gives the new linearisation's
    /// gradient exactly (a free segment's `R` takes the rigid motions of its new point for null
    /// space first); `None` (the default here, and the paper's): every factor linearised anew
    /// takes its new information. A merge of such maps is a quasi-Newton step rather than a
    /// Gauss-Newton one, to the same fixed point, and a delta sends such a factor as its
    /// right-hand side alone: its numbers fall from about `n²/2` to `n`. [`KEEP_INFORMATION`] is
    /// what the distributed defaults use.
    pub keep_information: Option<Relinearise>,
    /// In feedback rounds ([`recondense`](super::recondense)) of a sparse map, a robot whose
    /// landmarks the global map moved by at most this (m) refits its previous condensation
    /// instead of solving its graph with them held and condensing it anew: one linearisation at
    /// the new point and one pass over the previous Bayes net, the previous information with
    /// the new gradient (quasi-Newton; the same fixed point). `None` (the paper's): every round
    /// condenses anew. [`REFIT_BELOW`] is the distributed defaults'. Under a robust kernel every
    /// round condenses anew: refitted rounds contracted too slowly (MRCLAM set 6 with Cauchy
    /// still moved 1.4e-7 m after 50 rounds, against 42 rounds to 1e-9 m condensing anew).
    pub refit_below: Option<f64>,
    /// In feedback rounds that condense anew, solve the robot's poses again with its landmarks
    /// held at the team's estimate before linearising (`true`, the default here, with the
    /// paper's options, and the asynchronous run's, where the factors then travel in fewer
    /// bytes), or linearise at the poses the previous condensation's Bayes net gives for the
    /// merge's move (`false`, the offline distributed defaults). Either way the merge of the maps
    /// is a Gauss-Newton step of the whole team's problem from the point linearised at, so the
    /// rounds end at the same fixed point; without the solve a round costs about half (with
    /// dense maps and the SQP merge the rounds then contract somewhat more slowly). The poses are
    /// solved in any case under a robust kernel (the rounds then contract only linearly, and
    /// solved poses make each count: MRCLAM set 6 with Cauchy still moved 8e-7 m after 50 rounds
    /// without, against 42 rounds to 1e-9 m with) and in a round whose merge released some of
    /// the robot's copies.
    pub resolve_poses: bool,
    /// Round each factor's square-root information `R` to single precision, with the
    /// right-hand side (double) that keeps the factor's gradient exactly, so that `R` travels in
    /// 4 bytes a number instead of 8 (`true` in the distributed and asynchronous defaults;
    /// `false` here and in the paper's options). The rounded information (each entry within
    /// 6e-8 of itself) sets how a merge weighs the maps, and how fast feedback rounds contract,
    /// but not where they end: the gradients decide that, and they are kept. A factor whose
    /// entries leave the range of 32-bit floats, or whose gradient no right-hand side keeps,
    /// stays double.
    pub single_precision: bool,
    /// In a mission, a version after the first solves only the measurements new since the
    /// previous version (those with a pose after the last one it covered, with the older
    /// sightings of the landmarks they see), the poses before them held at their estimate, and
    /// condenses only the segments it adds; the previous version's factors stay as they were
    /// ([`Condensation::windowed`](super::Condensation::windowed)). A version then costs what
    /// the new part costs, however long the mission. Needs [`LocalOptions::warm_start`] and held
    /// segments before it (a sparse map); a version where the window does not apply condenses the
    /// whole graph. The map during the mission is then an estimate whose old poses do not move;
    /// feedback rounds after it solve the whole graph and end at the same fixed point (`true` in
    /// the asynchronous defaults, `false` here and in the paper's options).
    pub window: bool,
}

/// The thresholds under which a segment keeps its information
/// ([`LocalOptions::keep_information`]) in the distributed defaults: 1 m and 30 mrad of change
/// of shape. The information sets only how fast the feedback rounds contract (a change of a few
/// per cent of it, a few per cent of the step), never where they end.
pub const KEEP_INFORMATION: Relinearise = Relinearise { translation: 1.0, rotation: 0.03 };

/// Feedback thresholds for [`LocalOptions::feedback_keep`]: 0.1 µm and 0.01 µrad of change of a
/// segment's shape. A kept factor's linearisation point is off by up to these, which moves the end
/// point by about a tenth of them (with every relinearised factor taking its new information: on
/// city 6 x 400 an asynchronous run ended 1.8e-8 m from the centralized map with these, sending 70%
/// of the bytes of relinearising every factor).
pub const FEEDBACK_KEEP: Relinearise = Relinearise { translation: 1e-7, rotation: 1e-8 };

/// The landmark move (m) under which a feedback round refits the previous condensation
/// ([`LocalOptions::refit_below`]) in the distributed defaults.
pub const REFIT_BELOW: f64 = 1e-2;

impl Default for LocalOptions {
    fn default() -> Self {
        LocalOptions {
            lm: LmParams::tight().with_linear_solver(LinearSolverKind::SparseCholesky),
            partition: Partition::default(),
            factors: FactorOptions::default(),
            init: Initialisation::default(),
            relinearise: None,
            held_segments: 0,
            warm_start: false,
            retry: true,
            feedback_keep: None,
            keep_information: None,
            refit_below: None,
            resolve_poses: true,
            single_precision: false,
            window: false,
        }
    }
}

impl LocalOptions {
    /// Checks the settings and that they combine, before any work.
    ///
    /// # Errors
    /// [`Slam2dError::InvalidParameter`] naming the setting: keyframes every 0 poses; held
    /// segments without keyframes, or with the latest pose shared (it would be held back);
    /// relinearisation thresholds that are not positive.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: &str| Err(Slam2dError::InvalidParameter(m.into()));
        if self.partition.keyframes == Keyframes::Every(0) {
            return bad("keyframes every 0 poses");
        }
        if self.held_segments > 0 && self.partition.keyframes == Keyframes::None {
            return bad("holding back segments needs keyframes (every n poses, or auto)");
        }
        if self.held_segments > 0 && self.partition.latest_pose {
            return bad(
                "held segments and sharing the latest pose exclude each other: the latest pose is held back",
            );
        }
        if let Some(r) = self.relinearise
            && (r.translation.is_nan() || r.rotation.is_nan() || r.translation <= 0.0 || r.rotation <= 0.0)
        {
            return bad("relinearisation thresholds must be positive");
        }
        Ok(())
    }
}

/// How the global module solves the merge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MergeMethod {
    /// The constrained factor graph (base frames, global landmarks, each robot's copies, the
    /// frame constraints) by SQP with the QP back end of [`MergeOptions::sqp`] (the paper's
    /// method).
    Sqp,
    /// The frame constraints substituted into the map factors and the unconstrained problem
    /// solved by Levenberg-Marquardt, then Gauss-Newton until the step is below
    /// `polish_step_tol` (0: no polish) ([`merge_by_substitution`](super::merge_by_substitution)).
    /// The same optimum, the same covariances, in feedback rounds Gauss-Newton steps to the same
    /// fixed point, and
    /// with association rejection the same releases.
    Substitution {
        /// Gauss-Newton after LM until the step is below this (0: none).
        polish_step_tol: f64,
    },
}

/// Settings of the global module.
#[derive(Debug, Clone, PartialEq)]
pub struct MergeOptions {
    /// How the merge is solved (default: SQP).
    pub method: MergeMethod,
    /// The robot whose frame the map is expressed in (default: first by name among the maps).
    pub anchor: Option<String>,
    /// The robot whose local frame `shared.g2o` is written in (the scenario's first robot by
    /// name). If its map is not among those merged, the shared factors cannot be placed and are
    /// left out.
    pub shared_frame: Option<String>,
    /// SQP settings (backend: direct elimination by default).
    pub sqp: SqpParams,
    /// Compute each landmark's marginal covariance (skipped above this many landmarks, as the
    /// joint covariance is dense).
    pub covariance_limit: usize,
    /// Reject wrong inter-robot associations (default `None`: every association is kept, the
    /// paper's method). First by consensus: every robot's frame is placed by the largest set of
    /// its copies that agree with the robots placed before it, and a copy that disagrees with
    /// where the others put its landmark (beyond this χ² threshold under both copies'
    /// marginals) is released before the first merge, unless tying it back would raise the
    /// merge's `χ²` by no more than this threshold. Then, after each merge, every robot's copy
    /// of the two landmarks worst explained ([`CopyTest::d2`](super::CopyTest::d2)) is tried
    /// released; the one whose release lowers `χ²` most is released if that drop exceeds this
    /// threshold, and so on until no release passes. The drop of a right association is about
    /// χ²(2); see [`association_threshold`]. The kept associations stay hard constraints. With
    /// [`MergeMethod::Substitution`] the candidates are ranked by a score test on the current
    /// solution and only the best are merged; of two copies that disagree alone (a landmark only
    /// two robots see: either release explains the data), the copy of the robot whose copies
    /// disagree with other robots' more often goes first.
    pub reject_associations: Option<f64>,
    /// The merge by substitution stops once Levenberg-Marquardt lowers the error by less than
    /// this fraction in an iteration (default 1e-10, [`LmParams::tight`]). A whole distributed
    /// solve with feedback rounds merges first at [`COARSE_FIRST_MERGE`]: the rounds, Gauss-Newton
    /// steps, take the map the rest of the way.
    pub relative_tol: f64,
    /// Merge maps that carry the same measurements under two names instead of refusing them
    /// ([`Slam2dError::DoubleCounted`](crate::Slam2dError::DoubleCounted)), counting that data
    /// twice: only for measuring what double counting does to the covariances (default false).
    pub allow_double_counting: bool,
}

/// The relative tolerance of the first merge of a distributed solve with feedback rounds
/// ([`MergeOptions::relative_tol`]): on city 16 x 2000 it stops after 4-5 iterations instead of
/// 12, and the rounds end within 3e-12 m of the same map after as many rounds. (A sparse map's
/// segments are condensed by Cholesky, which leaves their least-squares residuals out of the
/// factors: the merge's error holds no such constant, and 1e-4 of it stops where 1e-5 of the
/// error with them did.)
pub const COARSE_FIRST_MERGE: f64 = 1e-4;

/// The relative tolerance of each robot's own solve before the first condensation of a
/// distributed solve with feedback rounds, without robust kernels (the local
/// [`LmParams::relative_error_tol`]): the rounds relinearise every robot at the team's estimate,
/// so the point of the first condensation need not be its optimum to the last digit. On city
/// 8 x 1500 s3 the robots' solves take one or two iterations fewer, and on five cities (4 x 500
/// to 16 x 2000) the rounds end within 1.3e-12 m of the same map, after as many rounds.
pub const COARSE_FIRST_SOLVE: f64 = 1e-3;

impl Default for MergeOptions {
    fn default() -> Self {
        MergeOptions {
            method: MergeMethod::Sqp,
            anchor: None,
            shared_frame: None,
            sqp: SqpParams::default(),
            covariance_limit: 600,
            reject_associations: None,
            relative_tol: LmParams::tight().relative_error_tol,
            allow_double_counting: false,
        }
    }
}

impl MergeOptions {
    /// Checks the settings and that they combine, before any work.
    ///
    /// # Errors
    /// [`Slam2dError::InvalidParameter`] naming the setting: a rejection threshold that is not
    /// positive, a polish tolerance that is negative.
    pub fn validate(&self) -> Result<()> {
        if let Some(t) = self.reject_associations
            && (t.is_nan() || t <= 0.0)
        {
            return Err(Slam2dError::InvalidParameter(format!(
                "the association threshold must be positive, got {t}"
            )));
        }
        if !(self.relative_tol > 0.0 && self.relative_tol < 1.0) {
            return Err(Slam2dError::InvalidParameter(format!(
                "the merge's relative tolerance must be in (0, 1), got {}",
                self.relative_tol
            )));
        }
        if let MergeMethod::Substitution { polish_step_tol } = self.method
            && (polish_step_tol.is_nan() || polish_step_tol < 0.0)
        {
            return Err(Slam2dError::InvalidParameter(format!(
                "the polish tolerance must be at least 0, got {polish_step_tol}"
            )));
        }
        Ok(())
    }

    /// Sets the QP backend.
    pub fn with_backend(mut self, b: QpBackend) -> Self {
        self.sqp.backend = b;
        self
    }
}

/// The χ²(2) quantile with false-alarm probability `p`: `−2 ln p` (for `p = 1e-6`, 27.6).
pub fn association_threshold(p: f64) -> f64 {
    -2.0 * p.ln()
}

/// Options of a whole distributed solve. The default is the best pipeline we know: sparse
/// contributed maps ([`Keyframes::Auto`]) with their information in single precision
/// ([`LocalOptions::single_precision`]), the merge by substitution, and feedback rounds until
/// the map moves by at most 1e-9 m (at most 50): the centralized optimum, from maps no larger
/// than the dense ones. [`DistributedOptions::paper`] is the paper's method.
#[derive(Debug, Clone, PartialEq)]
pub struct DistributedOptions {
    /// The local module.
    pub local: LocalOptions,
    /// The global module.
    pub merge: MergeOptions,
    /// Rounds of relinearisation with global feedback ([`recondense`](super::recondense)) after
    /// the first merge, at most (default 50; the paper's method: 0). Most problems stop well before
    /// the cap by [`DistributedOptions::feedback_tol`]; large residuals under a robust kernel or
    /// long bearing-range chains converge only linearly (MRCLAM with Cauchy: 42 rounds).
    pub feedback_rounds: usize,
    /// A round is taken only while the global map has moved by more than this (m, the largest
    /// change of a landmark or a base frame's origin, [`GlobalMap::largest_change`]) since the map
    /// the robots last re-condensed at (default 1e-9): the rule of asynchronous runs too.
    pub feedback_tol: f64,
    /// Robots condensed side by side, on this many threads (default: the machine's cores). The
    /// result is the same whatever the number: each robot's condensation runs on one thread.
    pub threads: usize,
}

impl Default for DistributedOptions {
    fn default() -> Self {
        let mut local = LocalOptions::default();
        local.partition.keyframes = Keyframes::Auto;
        local.refit_below = Some(REFIT_BELOW);
        local.resolve_poses = false;
        local.single_precision = true;
        DistributedOptions {
            local,
            merge: MergeOptions {
                method: MergeMethod::Substitution { polish_step_tol: 0.0 },
                ..MergeOptions::default()
            },
            feedback_rounds: 50,
            ..DistributedOptions::paper()
        }
    }
}

impl DistributedOptions {
    /// The paper's method: dense contributed maps (every pose eliminated), the SQP merge with
    /// direct elimination of the constraints, no feedback rounds.
    pub fn paper() -> Self {
        DistributedOptions {
            local: LocalOptions::default(),
            merge: MergeOptions::default(),
            feedback_rounds: 0,
            feedback_tol: 1e-9,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        }
    }
}

impl DistributedOptions {
    /// Checks the settings of both modules and that they combine, before any work.
    ///
    /// # Errors
    /// [`Slam2dError::InvalidParameter`] naming the setting ([`LocalOptions::validate`],
    /// [`MergeOptions::validate`]); a feedback tolerance that is negative or not a number.
    pub fn validate(&self) -> Result<()> {
        self.local.validate()?;
        self.merge.validate()?;
        if self.feedback_tol.is_nan() || self.feedback_tol < 0.0 {
            return Err(Slam2dError::InvalidParameter(format!(
                "the feedback tolerance must be at least 0, got {}",
                self.feedback_tol
            )));
        }
        Ok(())
    }
}
