//! `cfgslam solve`: a scenario solved offline by the distributed method (every robot condensed,
//! all maps merged) or centrally; writes the global map, and optionally a JSON report and an SVG.

use super::{CliError, InitArgs, Precision, RobustArgs, to_json, warn_wrong_basin, write_file};
use crate::figure::{LabeledMap, figure_for};
use clap::{Args, ValueEnum};
use serde::Serialize;
use slam2d::distributed::{Keyframes, MergeMethod, association_threshold};
use slam2d::format::write_map_with_covariances;
use slam2d::graph::FactorOptions;
use slam2d::incremental::Initialisation;
use slam2d::score::{AssociationScore, landmark_rmse};
use slam2d::sim::read_wrong_associations;
use slam2d::{CentralizedOptions, DistributedOptions, Scenario, solve_centralized, solve_distributed};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `cfgslam solve`.
#[derive(Args)]
pub struct SolveArgs {
    /// Scenario directory.
    dir: PathBuf,
    /// Which method.
    #[arg(long, value_enum, default_value_t = Method::Distributed)]
    method: Method,
    /// The paper's method (distributed only): dense contributed maps, the SQP merge with direct
    /// elimination, no feedback rounds. --keyframes, --backend and --feedback given too apply on
    /// top of it.
    #[arg(long)]
    paper: bool,
    /// How the distributed merge is solved: SQP with a QP back end, or by substitution (the
    /// default; with --paper, direct).
    #[arg(long, value_enum)]
    backend: Option<Backend>,
    /// The robot whose frame the map is written in (default: first by name).
    #[arg(long)]
    anchor: Option<String>,
    /// The map file to write.
    #[arg(long)]
    out: PathBuf,
    /// A JSON report to write.
    #[arg(long)]
    report: Option<PathBuf>,
    /// An SVG picture to write.
    #[arg(long)]
    svg: Option<PathBuf>,
    /// A directory (created) to write each robot's trajectory to, as `trajectory_<NAME>.g2o`
    /// (VERTEX_SE2 lines in the map's frame; of a distributed solve, the last linearisation
    /// point).
    #[arg(long)]
    trajectories: Option<PathBuf>,
    /// Also write the centralized graph (global frame, initial values, anchor FIX) as one g2o
    /// file for another solver (e.g. bench/compare_gtsam.py).
    #[arg(long)]
    export_graph: Option<PathBuf>,
    #[command(flatten)]
    robust: RobustArgs,
    #[command(flatten)]
    init: InitArgs,
    /// Detect wrong inter-robot associations in the merge and release them (distributed
    /// only): copies that disagree with the consensus of the robots' maps, and copies whose
    /// release lowers the merge's χ² by more than the χ²(2) quantile at 1e-6 (27.6). With
    /// wrong_associations.txt in the scenario, the report gives precision and recall.
    #[arg(long)]
    reject_associations: bool,
    /// Keyframes kept in each contributed map (distributed only): none (the paper's dense
    /// maps), a number N (every N-th pose), or auto (the smallest map; the default). The merged
    /// map is the same; sparse maps are smaller on long trajectories.
    #[arg(long, value_name = "none|N|auto")]
    keyframes: Option<Keyframes>,
    /// At most this many rounds of relinearisation with global feedback after the first merge
    /// (distributed only), while a round moves the map by more than 1e-9 m (default 50; with
    /// --paper, 0). Each round is one Gauss-Newton step of the centralized problem.
    #[arg(long)]
    feedback: Option<usize>,
    /// The precision of each contributed map's square-root information (distributed only):
    /// single (the default; with --paper, double) rounds it to 32-bit floats with the
    /// right-hand side that keeps its gradient (half the bytes; the feedback rounds end at the
    /// same map), double keeps 64-bit floats.
    #[arg(long, value_enum)]
    information: Option<Precision>,
    /// Levenberg-Marquardt iterations at most, of the centralized solve and of each robot's own
    /// solve (default 100, as GTSAM's). Long drifting trajectories (Victoria Park) need more.
    #[arg(long)]
    max_iterations: Option<usize>,
}

/// Which method solves the scenario.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Method {
    /// Each robot condenses its own measurements into a contributed map; the maps are merged
    /// (with the defaults, to the centralized optimum; --paper for the paper's method).
    Distributed,
    /// The naive approach: one graph with every measurement.
    Centralized,
}

/// How the distributed merge is solved.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Backend {
    /// Direct elimination of the constraints (the paper's method).
    Direct,
    /// Clarabel's interior-point QP solver (a cross-check).
    Clarabel,
    /// SQP as `direct`, with each QP's constraints substituted up front (every frame constraint
    /// gives its robot's copy explicitly) and the rest solved by sparse Cholesky: the same
    /// steps, faster on large merges.
    Explicit,
    /// No QP: the constraints substituted (`T ⊕ l` in place of each robot's copy) and the
    /// unconstrained problem solved by Levenberg-Marquardt. The same map; much faster on sparse
    /// maps of long runs.
    Substitution,
}

/// The name the report gives the merge of `options`.
fn backend_name(options: &DistributedOptions) -> &'static str {
    match (options.merge.method, options.merge.sqp.backend) {
        (MergeMethod::Substitution { .. }, _) => "substitution",
        (MergeMethod::Sqp, sqp::QpBackend::Clarabel) => "clarabel",
        (MergeMethod::Sqp, sqp::QpBackend::ExplicitSubstitution) => "explicit-substitution",
        (MergeMethod::Sqp, _) => "direct-elimination",
    }
}

/// A released copy, as the report lists it.
#[derive(Serialize)]
struct Released {
    robot: String,
    landmark: u64,
    d2: f64,
    chi2_drop: f64,
}

/// The JSON report of a solve. Fields a method does not have are left out.
#[derive(Serialize)]
struct SolveReport {
    method: &'static str,
    backend: &'static str,
    status: String,
    iterations: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    initial_error: Option<f64>,
    final_error: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    gradient_norm: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    optimize_seconds: Option<f64>,
    constraint_violation: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    stationarity: Option<f64>,
    raw_measurement_bytes: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    unplaced_robots: Option<Vec<String>>,
    robust: String,
    pose_error: slam2d::factors::PoseError,
    init: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    error_per_dof: Option<f64>,
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    distributed: Option<DistributedReport>,
    solve_seconds: f64,
    landmarks: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    landmark_rmse: Option<f64>,
}

/// The part of the report only a distributed solve has.
#[derive(Serialize)]
struct DistributedReport {
    contributed_map_bytes: usize,
    contributed_map_floats: usize,
    raw_measurement_floats: usize,
    condensation_seconds: Vec<f64>,
    merge_seconds: f64,
    /// Over all rounds, the slowest robot's condensation plus the merge: the time of a team.
    critical_path_seconds: f64,
    /// The first condensations and merge, then each feedback round.
    rounds: Vec<slam2d::distributed::RoundTime>,
    /// How far each kept feedback round moved the map (m).
    feedback_moves: Vec<f64>,
    excluded_robots: Vec<String>,
    feedback_rounds: usize,
    rejected_associations: Vec<Released>,
    merges: usize,
    keyframes: String,
    /// The centralized objective at this solution (each robot's last linearisation point and
    /// the merged landmarks): against the centralized solve's final_error, how near the
    /// centralized optimum the team ended. Absent when a robot was left out of the merge.
    #[serde(skip_serializing_if = "Option::is_none")]
    centralized_error: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    association_precision: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    association_recall: Option<f64>,
}

impl SolveArgs {
    /// Refuses flags that do not apply to the chosen method, before any work.
    fn check(&self) -> Result<(), CliError> {
        if self.max_iterations == Some(0) {
            return Err(CliError::Input("--max-iterations must be at least 1".into()));
        }
        if self.method == Method::Centralized {
            let distributed_only = [
                ("--paper", self.paper),
                ("--backend", self.backend.is_some()),
                ("--keyframes", self.keyframes.is_some()),
                ("--feedback", self.feedback.is_some()),
                ("--information", self.information.is_some()),
                ("--reject-associations", self.reject_associations),
            ];
            if let Some((flag, _)) = distributed_only.iter().find(|(_, set)| *set) {
                return Err(CliError::Input(format!("{flag} applies to --method distributed only")));
            }
        }
        Ok(())
    }

    /// The distributed options these arguments choose: the defaults, or with --paper the
    /// paper's method, with the flags given on top.
    fn distributed_options(&self, factors: FactorOptions, init: &Initialisation) -> DistributedOptions {
        let mut options =
            if self.paper { DistributedOptions::paper() } else { DistributedOptions::default() };
        if let Some(rounds) = self.feedback {
            options.feedback_rounds = rounds;
        }
        if let Some(keyframes) = self.keyframes {
            options.local.partition.keyframes = keyframes;
        }
        if let Some(p) = self.information {
            options.local.single_precision = p.single();
        }
        options.local.factors = factors;
        options.local.init = init.clone();
        if let Some(n) = self.max_iterations {
            options.local.lm.max_iterations = n;
        }
        options.merge.anchor = self.anchor.clone();
        if self.reject_associations {
            options.merge.reject_associations = Some(association_threshold(1e-6));
        }
        let sqp_with = |backend| (MergeMethod::Sqp, backend);
        let (method, backend) = match self.backend {
            None => (options.merge.method, options.merge.sqp.backend),
            Some(Backend::Direct) => sqp_with(sqp::QpBackend::DirectElimination),
            Some(Backend::Clarabel) => sqp_with(sqp::QpBackend::Clarabel),
            Some(Backend::Explicit) => sqp_with(sqp::QpBackend::ExplicitSubstitution),
            Some(Backend::Substitution) => {
                (MergeMethod::Substitution { polish_step_tol: 0.0 }, options.merge.sqp.backend)
            }
        };
        options.merge.method = method;
        options.merge.sqp.backend = backend;
        super::on_threads(options)
    }
}

/// Solves the scenario and writes what was asked for.
pub fn exec(args: SolveArgs) -> Result<(), CliError> {
    args.check()?;
    let factors = args.robust.factor_options()?;
    let init = args.init.initialisation()?;
    let options = args.distributed_options(factors, &init);
    if args.method == Method::Distributed {
        options.validate()?;
    }
    let scenario = Scenario::load(&args.dir)?;
    if let Some(a) = &args.anchor {
        scenario.robot(a)?;
    }
    let raw_measurement_bytes = scenario.raw_floats() * 8;
    if let Some(p) = &args.export_graph {
        slam2d::centralized::export_global_graph(&scenario, p)?;
    }
    let start = Instant::now();
    let (map, covariances, trajectories, mut report) = match args.method {
        Method::Centralized => {
            let mut central = CentralizedOptions {
                anchor: args.anchor.clone(),
                factors,
                init: init.clone(),
                ..Default::default()
            };
            if let Some(n) = args.max_iterations {
                central.lm.max_iterations = n;
            }
            let s = solve_centralized(&scenario, &central)?;
            warn_wrong_basin("the centralized solve", &s.fit, &factors, &init);
            for robot in &s.unplaced {
                warn_left_out(&scenario, robot)?;
            }
            let report = SolveReport {
                method: "centralized",
                backend: "levenberg-marquardt (sparse cholesky)",
                status: format!("{:?}", s.report.status),
                iterations: s.report.iterations.len(),
                initial_error: Some(s.report.initial_error),
                final_error: s.report.final_error,
                gradient_norm: Some(s.gradient_norm),
                optimize_seconds: Some(s.optimize_seconds),
                constraint_violation: 0.0,
                stationarity: None,
                raw_measurement_bytes,
                unplaced_robots: Some(s.unplaced.clone()),
                robust: factors.to_string(),
                pose_error: factors.pose_error,
                init: init.to_string(),
                error_per_dof: Some(s.fit.normalised()),
                distributed: None,
                solve_seconds: 0.0,
                landmarks: 0,
                landmark_rmse: None,
            };
            (s.map, s.covariances, s.trajectories, report)
        }
        Method::Distributed => {
            let d = solve_distributed(&scenario, &options)?;
            for robot in &d.merged.excluded {
                warn_left_out(&scenario, robot)?;
            }
            for c in &d.condensations {
                warn_wrong_basin(&format!("robot {}'s local solve", c.map.robot), &c.fit, &factors, &init);
            }
            let r = &d.merged.report;
            let score = read_wrong_associations(&args.dir)?.map(|wrong| {
                AssociationScore::of(&wrong, d.merged.rejected.iter().map(|t| (t.robot.as_str(), t.landmark)))
            });
            if let Some(s) = &score {
                say!(
                    "wrong associations: {} injected, {} released, {} of them right",
                    s.injected,
                    s.released,
                    s.right
                );
            }
            let report = SolveReport {
                method: "distributed",
                backend: backend_name(&options),
                status: r.status(),
                iterations: r.iterations(),
                initial_error: None,
                final_error: r.objective() / 2.0,
                gradient_norm: None,
                optimize_seconds: None,
                constraint_violation: r.constraint_violation(),
                stationarity: match r {
                    slam2d::distributed::MergeReport::Sqp(s) => Some(s.stationarity),
                    slam2d::distributed::MergeReport::Substitution(_) => None,
                },
                raw_measurement_bytes,
                unplaced_robots: None,
                robust: factors.to_string(),
                pose_error: factors.pose_error,
                init: init.to_string(),
                error_per_dof: None,
                distributed: Some(DistributedReport {
                    contributed_map_bytes: d.contributed_bytes(),
                    contributed_map_floats: d.condensations.iter().map(|c| c.map.floats()).sum(),
                    raw_measurement_floats: d.condensations.iter().map(|c| c.raw_floats).sum(),
                    condensation_seconds: d.condensations.iter().map(|c| c.seconds).collect(),
                    merge_seconds: d.merged.seconds,
                    critical_path_seconds: d.critical_path_seconds(),
                    rounds: d.rounds.clone(),
                    feedback_moves: d.history.windows(2).map(|w| w[1].largest_change(&w[0])).collect(),
                    excluded_robots: d.merged.excluded.clone(),
                    feedback_rounds: d.history.len() - 1,
                    rejected_associations: d
                        .merged
                        .rejected
                        .iter()
                        .map(|t| Released {
                            robot: t.robot.clone(),
                            landmark: t.landmark,
                            d2: t.d2,
                            chi2_drop: t.drop,
                        })
                        .collect(),
                    merges: d.merged.merges,
                    keyframes: options.local.partition.keyframes.to_string(),
                    centralized_error: None,
                    association_precision: score.map(|s| s.precision()),
                    association_recall: score.map(|s| s.recall()),
                }),
                solve_seconds: 0.0,
                landmarks: 0,
                landmark_rmse: None,
            };
            let trajectories = d.trajectories();
            (d.merged.map, d.merged.covariances, trajectories, report)
        }
    };
    let seconds = start.elapsed().as_secs_f64();
    let method = report.method;
    write_map_with_covariances(
        &args.out,
        &map,
        &covariances,
        &format!("cfgslam solve {} --method {method}", args.dir.display()),
    )?;
    report.solve_seconds = seconds;
    if let Some(d) = report.distributed.as_mut()
        && d.excluded_robots.is_empty()
    {
        d.centralized_error =
            Some(slam2d::centralized::centralized_error(&scenario, &factors, &trajectories, &map.landmarks)?);
    }
    report.landmarks = map.landmarks.len();
    report.landmark_rmse = landmark_rmse(&map, &scenario);
    say!(
        "{method}: {} landmarks, {} base frames, {seconds:.3} s{}; wrote {}",
        map.landmarks.len(),
        map.bases.len(),
        report.landmark_rmse.map(|r| format!(", landmark RMSE {:.1} mm", r * 1e3)).unwrap_or_default(),
        args.out.display()
    );
    if let Some(p) = &args.report {
        write_file(p, &to_json(&report)?)?;
    }
    if let Some(dir) = &args.trajectories {
        write_trajectories(
            dir,
            &trajectories,
            &format!("cfgslam solve {} --method {method}", args.dir.display()),
        )?;
    }
    if let Some(p) = &args.svg {
        let fig = figure_for(
            &scenario,
            &format!("{}: {method}", args.dir.display()),
            &[LabeledMap { label: "global map, 95% ellipses".into(), map, covariances, trajectories }],
        );
        write_file(p, &fig.render())?;
    }
    Ok(())
}

/// Writes `trajectory_<NAME>.g2o` per robot into `dir`.
fn write_trajectories(
    dir: &std::path::Path,
    trajectories: &BTreeMap<String, BTreeMap<u64, slam2d::Pose2>>,
    header: &str,
) -> Result<(), CliError> {
    std::fs::create_dir_all(dir).map_err(|e| CliError::Input(format!("{}: {e}", dir.display())))?;
    for (name, poses) in trajectories {
        let text =
            slam2d::format::format_poses(poses, &format!("{header}\ntrajectory of robot {name}, map frame"));
        write_file(&dir.join(format!("trajectory_{name}.g2o")), &text)?;
    }
    Ok(())
}

/// Warns that `robot` is left out of the global map, naming what it shares with the others.
fn warn_left_out(scenario: &Scenario, robot: &str) -> Result<(), CliError> {
    let own = scenario.robot(robot)?;
    let others: std::collections::BTreeSet<u64> =
        scenario.robots.iter().filter(|r| r.name != robot).flat_map(|r| r.landmark_ids()).collect();
    let shared: Vec<u64> = own.landmark_ids().intersection(&others).copied().collect();
    let at = own.initial_landmarks();
    let coincide = shared.windows(2).all(|w| match (at.get(&w[0]), at.get(&w[1])) {
        (Some(a), Some(b)) => (a - b).norm() <= 1e-9 * (1.0 + a.norm()),
        _ => false,
    });
    let what = match shared.as_slice() {
        [] => "no landmark".to_string(),
        [j] => format!("only landmark {j} (its rotation against the others is unobservable)"),
        more if coincide => format!(
            "only landmarks {more:?}, which coincide in its map (as one landmark, its rotation against the \
             others is unobservable)"
        ),
        more => format!("landmarks {more:?}, not enough of them in the placed robots"),
    };
    eprintln!(
        "warning: robot {robot} is left out of the global map: it shares {what} with the other robots; a robot \
         is placed by two distinct landmarks it shares"
    );
    Ok(())
}
