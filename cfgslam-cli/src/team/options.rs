//! Settings of an asynchronous run.

use comms::ProtocolConfig;
use comms::sim::Faults;
use factorgraph::LmParams;
use slam2d::ParseError;
use slam2d::distributed::{
    DistributedOptions, KEEP_INFORMATION, Keyframes, LocalOptions, MergeMethod, MergeOptions, REFIT_BELOW,
    Relinearise,
};
use slam2d::{Result, Slam2dError};

/// Settings of an asynchronous run.
#[derive(Debug, Clone, PartialEq)]
pub struct AsyncOptions {
    /// Radio range on the robots' true positions (m); `None`: everyone always in range.
    pub radio_range: Option<f64>,
    /// Network faults (loss, duplication, delay).
    pub faults: Faults,
    /// Robots that fail: (name, mission step).
    pub failures: Vec<(String, u64)>,
    /// Partitions of the network (groups of node indices, in scenario order) that heal.
    pub partitions: Vec<comms::sim::Partition>,
    /// A robot publishes a new contributed map every this many steps (and at its last).
    pub condense_every: u64,
    /// A robot re-merges at most every this many ticks when its slots change (and at the end).
    pub merge_every: u64,
    /// Gossip at most this many ticks after the mission.
    pub max_settle_ticks: u64,
    /// Protocol settings.
    pub protocol: ProtocolConfig,
    /// The local module.
    pub local: LocalOptions,
    /// The global module.
    pub merge: MergeOptions,
    /// Relinearisation with global feedback after the mission: each robot re-condenses its
    /// measurements at its newest global map ([`recondense`](slam2d::distributed::recondense)) and publishes the result, up to this
    /// many times (default 50; the paper's method: 0). Merges of re-condensed maps are one
    /// Gauss-Newton step from the robot's previous global map ([`merge_step`](slam2d::distributed::merge_step)).
    pub feedback_rounds: usize,
    /// A robot re-condenses only while its global map has moved by more than this (m, largest
    /// change of a landmark or a base frame's origin) since the map its version was linearised at
    /// (default 1e-9).
    pub feedback_tol: f64,
    /// The merges by substitution during the mission stop once an iteration lowers the error
    /// by less than this fraction of it, or [`MergeOptions::relative_tol`] if that is looser
    /// (default [`MISSION_MERGE`]; the paper's method merges by SQP, which does not use it).
    /// With association rejection a mission's merges start afresh, and their trial merges stop
    /// at this tolerance too: 1e-6 of an error of 1e4 is well under a thousandth of the χ² a
    /// release must explain. The merges after the mission, which the feedback rounds start
    /// from, stop at [`MergeOptions::relative_tol`].
    pub mission_merge_tol: f64,
}

/// The relative tolerance of a mission's merges ([`AsyncOptions::mission_merge_tol`]). Each
/// merge of a mission starts from the last one, so the next merge goes on where this one
/// stopped, and none of them is a final map. On city 4 x 1600 the landmark RMSE along the
/// mission is the same to the millimetre as with 1e-10, and so are the final maps and the bytes;
/// the merges of the mission's last quarter take about half the time.
pub const MISSION_MERGE: f64 = 1e-6;

impl Default for AsyncOptions {
    /// The pipeline of [`DistributedOptions::default`](slam2d::distributed::DistributedOptions)
    /// on a team: sparse contributed maps (`Keyframes::Auto`, information in single precision)
    /// relinearised with thresholds
    /// ([`Relinearise::default`]), two segments held back, optimisers warm-started, the merge by
    /// substitution, and up to 50 feedback rounds after the mission; a segment linearised anew
    /// keeps its information while its shape holds ([`KEEP_INFORMATION`]), so that it travels as
    /// its right-hand side; feedback rounds near the end refit the previous condensation
    /// ([`REFIT_BELOW`]): the centralized optimum at the end. During the mission each version
    /// after the first solves and condenses only what is new ([`LocalOptions::window`]), and each
    /// merge starts from the robot's last global map
    /// ([`merge_after`](slam2d::distributed::merge_after)).
    /// [`AsyncOptions::paper`] is the paper's method.
    fn default() -> Self {
        let paper = AsyncOptions::paper();
        let mut local = paper.local.clone();
        local.partition.keyframes = Keyframes::Auto;
        local.relinearise = Some(Relinearise::default());
        local.held_segments = 2;
        local.warm_start = true;
        local.keep_information = Some(KEEP_INFORMATION);
        local.refit_below = Some(REFIT_BELOW);
        local.single_precision = true;
        // Rounds that condense anew solve the poses again here (unlike the offline defaults):
        // linearised at the back-substituted poses, the factors sent after the mission of city
        // 8 x 1000 took 6% more bytes (20.5 against 19.3 MB) for 25% less feedback work.
        local.resolve_poses = true;
        local.window = true;
        AsyncOptions {
            local,
            merge: MergeOptions {
                method: MergeMethod::Substitution { polish_step_tol: 0.0 },
                ..paper.merge.clone()
            },
            feedback_rounds: 50,
            mission_merge_tol: MISSION_MERGE,
            ..paper
        }
    }
}

impl AsyncOptions {
    /// The paper's method on a team: dense contributed maps linearised at each robot's optimum,
    /// the SQP merge, no feedback.
    pub fn paper() -> Self {
        AsyncOptions {
            radio_range: None,
            faults: Faults::default(),
            failures: vec![],
            partitions: vec![],
            condense_every: 10,
            merge_every: 5,
            max_settle_ticks: 500,
            protocol: ProtocolConfig::default(),
            local: LocalOptions::default(),
            merge: MergeOptions { covariance_limit: 0, ..MergeOptions::default() },
            feedback_rounds: 0,
            feedback_tol: 1e-9,
            mission_merge_tol: LmParams::tight().relative_error_tol,
        }
    }

    /// The offline solve ([`solve_distributed`](slam2d::solve_distributed)) of the same
    /// pipeline: its robots' local solves, kernels and contributed maps, its merge and its
    /// feedback rounds. What only a run has (versions while the data grows, thresholds for
    /// repeating factors, warm starts) is left at the offline defaults: a run's last maps cover
    /// all the data, and feedback rounds end both at the same map.
    pub fn offline(&self) -> DistributedOptions {
        let defaults = DistributedOptions::default();
        DistributedOptions {
            local: LocalOptions {
                lm: self.local.lm.clone(),
                partition: self.local.partition,
                factors: self.local.factors,
                init: self.local.init.clone(),
                refit_below: self.local.refit_below,
                resolve_poses: self.local.resolve_poses,
                single_precision: self.local.single_precision,
                ..defaults.local.clone()
            },
            merge: MergeOptions { covariance_limit: defaults.merge.covariance_limit, ..self.merge.clone() },
            feedback_rounds: self.feedback_rounds,
            feedback_tol: self.feedback_tol,
            ..defaults
        }
    }

    /// Checks the settings and that they combine, before any work.
    ///
    /// # Errors
    /// [`Slam2dError::InvalidParameter`] naming the setting: a loss or duplication probability
    /// outside `[0, 1)`, a radio range that is not positive, a period or delay of 0, a delay range
    /// upside down; a mission merge tolerance outside `(0, 1)`; windowed versions without warm
    /// starts or held segments; the local and merge settings' own ([`LocalOptions::validate`],
    /// [`MergeOptions::validate`]).
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Slam2dError::InvalidParameter(m));
        for (name, p) in [("loss", self.faults.loss), ("duplicate", self.faults.duplicate)] {
            if !(0.0..1.0).contains(&p) {
                return bad(format!("{name} must be in [0, 1), got {p}"));
            }
        }
        if self.radio_range.is_some_and(|r| r.is_nan() || r <= 0.0) {
            return bad("the radio range must be positive".into());
        }
        if self.condense_every == 0 || self.merge_every == 0 {
            return bad("condense-every and merge-every must be at least 1".into());
        }
        if self.faults.min_delay == 0 || self.faults.max_delay < self.faults.min_delay {
            return bad(format!(
                "delays must satisfy 1 <= min <= max, got {}..={}",
                self.faults.min_delay, self.faults.max_delay
            ));
        }
        if !(self.mission_merge_tol > 0.0 && self.mission_merge_tol < 1.0) {
            return bad(format!(
                "the mission's merge tolerance must be in (0, 1), got {}",
                self.mission_merge_tol
            ));
        }
        if self.feedback_tol.is_nan() || self.feedback_tol < 0.0 {
            return bad(format!("the feedback tolerance must be at least 0, got {}", self.feedback_tol));
        }
        if self.local.window && (!self.local.warm_start || self.local.held_segments == 0) {
            return bad(
                "windowed versions need warm starts and held segments: the window starts from the last \
                 version's optimum, after the segments it covered"
                    .into(),
            );
        }
        self.local.validate()?;
        self.merge.validate()?;
        Ok(())
    }
}

/// A robot that fails at a mission step, read as `NAME@STEP`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotFailure {
    /// The robot's name.
    pub robot: String,
    /// The mission step at which it fails.
    pub step: u64,
}

impl std::str::FromStr for RobotFailure {
    type Err = ParseError;

    fn from_str(text: &str) -> std::result::Result<Self, ParseError> {
        let bad = |why: &str| ParseError(format!("a failure is NAME@STEP, got {text:?}: {why}"));
        let (robot, step) = text.split_once('@').ok_or_else(|| bad("no @"))?;
        let step = step.parse().map_err(|_| bad("STEP must be a non-negative integer"))?;
        Ok(RobotFailure { robot: robot.to_string(), step })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_and_its_offline_solve_share_the_pipeline() {
        // The one difference: a run's feedback rounds solve the poses again (fewer bytes).
        let mut offline_defaults = DistributedOptions::default();
        offline_defaults.local.resolve_poses = true;
        assert_eq!(AsyncOptions::default().offline(), offline_defaults);
        assert_eq!(AsyncOptions::paper().offline(), DistributedOptions::paper());
    }
}
