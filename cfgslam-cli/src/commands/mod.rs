//! One file per subcommand: its arguments (clap) and `exec`, which turns them into the
//! libraries' options, calls one library operation and prints or writes what it returns.

pub mod demo;
pub mod import;
pub mod keygen;
pub mod pipeline;
pub mod plot;
pub mod robot;
pub mod run;
pub mod score;
pub mod simulate;
pub mod solve;
pub mod team;

use clap::{Args, ValueEnum};
use slam2d::Slam2dError;
use slam2d::graph::{FactorOptions, Fit};
use slam2d::incremental::{IncrementalOptions, Initialisation};
use std::path::Path;

/// An error with the exit code it maps to: 1 for bad input or usage, 2 when the solver did not
/// reach its goal.
pub enum CliError {
    /// Bad input, options or usage.
    Input(String),
    /// The solver failed on valid input.
    Solver(String),
}

impl From<Slam2dError> for CliError {
    fn from(e: Slam2dError) -> Self {
        if e.is_solver_failure() { CliError::Solver(e.to_string()) } else { CliError::Input(e.to_string()) }
    }
}

/// Reads a text file given on the command line.
pub fn read_file(path: &Path) -> Result<String, CliError> {
    std::fs::read_to_string(path).map_err(|e| CliError::Input(format!("{}: {e}", path.display())))
}

/// `options` with its robots condensed side by side on the threads `--threads` gave.
pub fn on_threads(options: slam2d::DistributedOptions) -> slam2d::DistributedOptions {
    slam2d::DistributedOptions { threads: factorgraph::threads(), ..options }
}

/// The duration of `--FLAG SECONDS`.
pub fn seconds(flag: &str, s: f64) -> Result<std::time::Duration, CliError> {
    std::time::Duration::try_from_secs_f64(s)
        .map_err(|_| CliError::Input(format!("--{flag} {s}: seconds must be >= 0")))
}

/// Writes `text` to `path`, naming the file on failure.
pub fn write_file(path: &Path, text: &str) -> Result<(), CliError> {
    slam2d::format::write_atomic(path, text).map_err(|e| CliError::Input(format!("{}: {e}", path.display())))
}

/// `value` as pretty JSON.
pub fn to_json<T: serde::Serialize>(value: &T) -> Result<String, CliError> {
    serde_json::to_string_pretty(value).map(|s| s + "\n").map_err(|e| CliError::Input(e.to_string()))
}

/// The robust kernel on landmark observations.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Robust {
    /// Plain least squares.
    None,
    /// Huber: quadratic within the scale, linear beyond.
    Huber,
    /// Cauchy: redescending, for gross outliers.
    Cauchy,
    /// Graduated non-convexity with Geman-McClure: starts convex, ends robust.
    Gnc,
}

/// The precision a contributed map's information travels in (`--information`).
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Precision {
    /// Each factor's square-root information rounded to 32-bit floats, with the right-hand side
    /// that keeps its gradient: 4 bytes a number, the same end point of the feedback rounds.
    Single,
    /// 64-bit floats throughout (the paper's).
    Double,
}

impl Precision {
    /// Whether this is single precision.
    pub fn single(self) -> bool {
        self == Precision::Single
    }
}

/// How pose factors measure their error.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PoseErrorArg {
    /// The error pose's coordinates (x, y, θ), as g2o's EdgeSE2.
    Coordinates,
    /// The error pose's SE(2) logarithm, as GTSAM's Pose2 between factor in its default build.
    Logmap,
}

/// The factor arguments (robust kernel, pose error) `solve` and `run` share.
#[derive(Args)]
pub struct RobustArgs {
    /// Robust kernel on landmark observations (BR, EDGE_SE2_XY), in the local and the
    /// centralized solves.
    #[arg(long, value_enum, default_value_t = Robust::None)]
    pub robust: Robust,
    /// Scale of the robust kernel, in sigmas of the whitened residual (default 1 for huber and
    /// cauchy, 3 for gnc).
    #[arg(long)]
    pub robust_scale: Option<f64>,
    /// How pose factors (EDGE_SE2, EDGE_PRIOR_SE2) measure their error: the error pose's
    /// coordinates (g2o's EdgeSE2) or its logarithm (GTSAM's default). The two agree near the
    /// optimum of a consistent graph and differ where residuals are large.
    #[arg(long, value_enum, default_value_t = PoseErrorArg::Coordinates)]
    pub pose_error: PoseErrorArg,
}

impl RobustArgs {
    /// The factor options these arguments choose.
    pub fn factor_options(&self) -> Result<FactorOptions, CliError> {
        let scale = self.robust_scale.unwrap_or(if self.robust == Robust::Gnc { 3.0 } else { 1.0 });
        if !(scale.is_finite() && scale > 0.0) {
            return Err(CliError::Input(format!("--robust-scale must be positive, got {scale}")));
        }
        let (robust, gnc) = match self.robust {
            Robust::None => (None, None),
            Robust::Huber => (Some(factorgraph::RobustKernel::Huber { k: scale }), None),
            Robust::Cauchy => (Some(factorgraph::RobustKernel::Cauchy { k: scale }), None),
            Robust::Gnc => (None, Some(scale)),
        };
        let pose_error = match self.pose_error {
            PoseErrorArg::Coordinates => slam2d::factors::PoseError::Coordinates,
            PoseErrorArg::Logmap => slam2d::factors::PoseError::Logmap,
        };
        Ok(FactorOptions { robust, gnc, pose_error })
    }
}

/// How each robot's estimate is initialised.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Init {
    /// The file's initial values (dead reckoning).
    File,
    /// Growing windows in time order.
    Incremental,
}

/// The initialisation arguments of `solve`.
#[derive(Args)]
pub struct InitArgs {
    /// How each robot's estimate is initialised: from the file (dead reckoning), or
    /// incrementally in time order (growing windows re-optimised with a Cauchy kernel), which
    /// does not depend on how far dead reckoning drifts.
    #[arg(long, value_enum, default_value_t = Init::File)]
    pub init: Init,
    /// Poses added per window of --init incremental.
    #[arg(long, default_value_t = IncrementalOptions::default().window)]
    pub window: usize,
}

impl InitArgs {
    /// The initialisation these arguments choose.
    pub fn initialisation(&self) -> Result<Initialisation, CliError> {
        match self.init {
            Init::File => Ok(Initialisation::FromFile),
            Init::Incremental if self.window == 0 => {
                Err(CliError::Input("--window must be at least 1".into()))
            }
            Init::Incremental => Ok(Initialisation::Incremental(IncrementalOptions {
                window: self.window,
                ..Default::default()
            })),
        }
    }
}

/// Warns on stderr when `fit` says that `what` (a solve without robust kernels) most likely
/// stopped in a wrong basin ([`Fit::likely_wrong_basin`]).
pub fn warn_wrong_basin(what: &str, fit: &Fit, factors: &FactorOptions, init: &Initialisation) {
    if factors.kernel().is_none() && fit.likely_wrong_basin() {
        let advice = match init {
            Initialisation::FromFile => "try --init incremental; with outliers in the data, --robust",
            Initialisation::Incremental(_) => {
                "the noise models may be too tight, or the data hold outliers (--robust)"
            }
        };
        eprintln!(
            "warning: {what} ended with twice its error {:.2} times its degrees of freedom ({}), \
             where about 1 is expected: it may have stopped in a wrong basin; {advice}",
            fit.normalised(),
            fit.dof
        );
    }
}
