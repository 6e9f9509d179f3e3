//! `cfgslam`: multi-robot landmark SLAM with constrained factor graphs, from the command line.
//!
//! Exit codes: 0 success, 1 bad input or usage, 2 the solver failed.

/// `println!` that ends the process quietly (exit 141, as a shell reports SIGPIPE) when stdout
/// is a closed pipe (`cfgslam ... | head`), instead of panicking.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        if let Err(e) = writeln!(std::io::stdout(), $($arg)*)
            && e.kind() == std::io::ErrorKind::BrokenPipe
        {
            std::process::exit(141);
        }
    }};
}

mod svg;

use cfgslam_cli::team::{AsyncOptions, run_scenario};
use clap::{Parser, Subcommand, ValueEnum};
use serde_json::json;
use slam2d::distributed::DistributedOptions;
use slam2d::format::{GlobalMap, read_map, write_map};
use slam2d::incremental::{IncrementalOptions, Initialisation};
use slam2d::score::aligned_error;
use slam2d::sim::tracking_occluders;
use slam2d::{
    CentralizedOptions, Scenario, ScenarioKind, SimParams, Slam2dError, simulate, solve_centralized,
    solve_distributed,
};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;
use svg::Figure;

#[derive(Parser)]
#[command(name = "cfgslam", version, about = "Fully distributed multi-robot SLAM with constrained factor graphs", long_about = None)]
struct Cli {
    /// Threads for the sparse and dense factorisations (1: sequential, deterministic).
    #[arg(long, global = true, default_value_t = 1)]
    threads: usize,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate the paper's box scenario, condense every robot's map, merge them, and compare
    /// with the centralized solution; writes an SVG of the global map.
    #[command(after_help = "Example:\n  cfgslam demo --svg demo.svg")]
    Demo {
        /// Where to write the picture.
        #[arg(long, default_value = "cfgslam-demo.svg")]
        svg: PathBuf,
        /// Simulation seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Write a simulated scenario directory (the format of docs/FORMAT.md).
    #[command(
        after_help = "Examples:\n  cfgslam simulate box --seed 1 --out /tmp/box\n  cfgslam simulate city --robots 8 --steps 1000 --landmarks 500 --out /tmp/city"
    )]
    Simulate {
        /// Which scenario.
        kind: Kind,
        /// Seed of the noise and of the city layout.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output directory (created).
        #[arg(long)]
        out: PathBuf,
        /// Number of robots (default: the scenario's).
        #[arg(long)]
        robots: Option<usize>,
        /// Steps per robot (default: the scenario's).
        #[arg(long)]
        steps: Option<usize>,
        /// Number of landmarks (default: the scenario's).
        #[arg(long)]
        landmarks: Option<usize>,
        /// Sensor range in metres.
        #[arg(long)]
        range: Option<f64>,
        /// Field of view in degrees.
        #[arg(long)]
        fov: Option<f64>,
        /// Odometry translation sigma (m).
        #[arg(long)]
        odometry_sigma: Option<f64>,
        /// Bearing sigma (rad).
        #[arg(long)]
        bearing_sigma: Option<f64>,
        /// Range sigma (m).
        #[arg(long)]
        range_sigma: Option<f64>,
        /// Inject wrong data associations into the last robot's observations: each landmark it
        /// shares with another robot is picked with this probability and the picked ones swap
        /// labels in pairs; they are listed in wrong_associations.txt.
        #[arg(long, default_value_t = 0.0)]
        outliers: f64,
    },
    /// Solve a scenario and write the global map.
    #[command(
        after_help = "Examples:\n  cfgslam solve /tmp/box --method distributed --out map.g2o --report report.json --svg map.svg\n  cfgslam solve /tmp/box --method centralized --anchor r2 --out central.g2o"
    )]
    Solve {
        /// Scenario directory.
        dir: PathBuf,
        /// Which method.
        #[arg(long, value_enum, default_value_t = Method::Distributed)]
        method: Method,
        /// How the distributed merge is solved: SQP with a QP back end, or by substitution.
        #[arg(long, value_enum, default_value_t = Backend::Direct)]
        backend: Backend,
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
        /// Also write the centralized graph (global frame, initial values, anchor FIX) as one g2o
        /// file for another solver (e.g. bench/compare_gtsam.py).
        #[arg(long)]
        export_graph: Option<PathBuf>,
        /// Robust kernel on landmark observations (BR, EDGE_SE2_XY), in the local and the
        /// centralized solves.
        #[arg(long, value_enum, default_value_t = Robust::None)]
        robust: Robust,
        /// Scale of the robust kernel, in sigmas of the whitened residual (default 1 for huber
        /// and cauchy, 3 for gnc).
        #[arg(long)]
        robust_scale: Option<f64>,
        /// How each robot's estimate is initialised: from the file (dead reckoning), or
        /// incrementally in time order (growing windows re-optimised with a Cauchy kernel), which
        /// does not depend on how far dead reckoning drifts.
        #[arg(long, value_enum, default_value_t = Init::File)]
        init: Init,
        /// Poses added per window of --init incremental.
        #[arg(long, default_value_t = 25)]
        window: usize,
        /// Detect wrong inter-robot associations in the merge and release them (distributed
        /// only): a copy is released when releasing it lowers the merge's χ² by more than the
        /// χ²(2) quantile at 1e-6 (27.6). With wrong_associations.txt in the scenario, the
        /// report gives precision and recall.
        #[arg(long)]
        reject_associations: bool,
        /// Keyframes kept in each contributed map (distributed only): none (the paper's dense
        /// maps), a number N (every N-th pose), or auto (the smallest map). The merged map is
        /// the same; sparse maps are smaller on long trajectories.
        #[arg(long, default_value = "none")]
        keyframes: String,
        /// Rounds of relinearisation with global feedback after the first merge (distributed
        /// only; 0 is the paper's method). Each round is one Gauss-Newton step of the centralized
        /// problem: 3 rounds reach it to about 1e-7 m.
        #[arg(long, default_value_t = 0)]
        feedback: usize,
    },
    /// The asynchronous multi-robot run: robots move, condense periodically, gossip their slots
    /// over a simulated radio network with faults, and merge; writes each robot's final global
    /// map and a JSON timeline.
    #[command(
        after_help = "Examples:\n  cfgslam run /tmp/box --out /tmp/box-run\n  cfgslam run /tmp/city --radio-range 30 --loss 0.3 --fail r1@200 --seed 7 --out /tmp/city-run"
    )]
    Run {
        /// Scenario directory (truth poses give the robots' positions for the radio range).
        dir: PathBuf,
        /// Radio range in metres (default: everyone always in range).
        #[arg(long)]
        radio_range: Option<f64>,
        /// Message loss probability.
        #[arg(long, default_value_t = 0.0)]
        loss: f64,
        /// Message duplication probability.
        #[arg(long, default_value_t = 0.0)]
        duplicate: f64,
        /// Largest delivery delay in ticks (delays are uniform in 1..=this).
        #[arg(long, default_value_t = 1)]
        max_delay: u64,
        /// A robot that fails at a mission step, as NAME@STEP (repeatable).
        #[arg(long = "fail")]
        failures: Vec<String>,
        /// Publish a new contributed map every this many steps.
        #[arg(long, default_value_t = 10)]
        condense_every: u64,
        /// Seed of the network faults.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output directory (created): map_<NAME>.g2o per robot and timeline.json.
        #[arg(long)]
        out: PathBuf,
        /// Robust kernel on landmark observations in every robot's local solve.
        #[arg(long, value_enum, default_value_t = Robust::None)]
        robust: Robust,
        /// Scale of the robust kernel (default 1 for huber and cauchy, 3 for gnc).
        #[arg(long)]
        robust_scale: Option<f64>,
        /// Keyframes in the contributed maps: none, N or auto (as for solve).
        #[arg(long, default_value = "none")]
        keyframes: String,
        /// Every robot's merges detect and release wrong inter-robot associations.
        #[arg(long)]
        reject_associations: bool,
        /// After the mission, each robot re-condenses its measurements at its newest global map
        /// and publishes that version, at most this many times and while its map still moves
        /// by more than 1e-9 m (0: the paper's method). The team converges to the centralized
        /// optimum.
        #[arg(long, default_value_t = 0)]
        feedback: usize,
        /// Relinearise with thresholds, as METRES,RADIANS (e.g. 0.05,0.0015, the library's
        /// default): with --keyframes, a robot keeps a segment's factor while the segment keeps
        /// its shape within these (its rigid motion taken out), so a new version repeats most
        /// factors of the last and travels as a delta. `never`: a segment keeps its factor while
        /// its variables and measurements stay the same (fewest bytes; the whole map may turn
        /// about the anchor by a fraction of its uncertainty).
        #[arg(long)]
        relinearise: Option<String>,
        /// With --keyframes, hold back the newest N segments of each robot's map: 1 sends a
        /// segment once it is complete, 2 once the robot has moved on past it (fewer versions,
        /// fewer bytes, later news). The last version covers everything.
        #[arg(long, default_value_t = 0)]
        held_segments: usize,
        /// Send every map whole, never as a delta against an older version (the paper's way).
        #[arg(long)]
        whole_maps: bool,
        /// Start each robot's optimiser from its previous version's optimum instead of from
        /// dead reckoning: long runs condense about twice as fast; the maps agree with the
        /// default's to the optimiser's stop (about 1e-7).
        #[arg(long)]
        warm_start: bool,
    },
    /// Convert a real data set into a scenario directory (docs/FORMAT.md).
    #[command(subcommand)]
    Import(ImportCommand),
    /// Landmark RMSE (and base-frame error) of a map after SE(2) alignment onto the truth.
    #[command(after_help = "Example:\n  cfgslam score /tmp/box map.g2o")]
    Score {
        /// Scenario directory (with truth_landmarks.g2o).
        dir: PathBuf,
        /// The map to score.
        map: PathBuf,
    },
    /// Draw truth landmarks and true paths, maps from files (aligned onto the truth when it is
    /// present) and, with --solve, a solution computed now: its estimated paths in the global
    /// frame, base frames and 95% covariance ellipses.
    #[command(
        after_help = "Examples:\n  cfgslam plot /tmp/box map.g2o central.g2o --out maps.svg\n  cfgslam plot /tmp/box --solve distributed --out solved.svg"
    )]
    Plot {
        /// Scenario directory.
        dir: PathBuf,
        /// Maps to draw (aligned onto the truth when it is present).
        maps: Vec<PathBuf>,
        /// Also solve the scenario with this method and draw its paths, base frames and ellipses.
        #[arg(long, value_enum)]
        solve: Option<Method>,
        /// The picture's title (default: the scenario directory).
        #[arg(long)]
        title: Option<String>,
        /// The SVG to write.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Subcommand)]
enum ImportCommand {
    /// A UTIAS MRCLAM folder (plain or gzipped files): one pose per camera image with landmarks,
    /// exact unicycle integration of the held velocity commands, odometry noise growing with the
    /// elapsed time, range sigma growing with the range; robot sightings and misread barcodes
    /// dropped and counted; Vicon truth interpolated at the pose times.
    #[command(
        after_help = "Examples:\n  cfgslam import mrclam ../shared/data/mrclam6 --out /tmp/mrclam6\n  cfgslam import mrclam ../shared/data/mrclam1 --fix-truth-swap 11,17 --out /tmp/mrclam1"
    )]
    Mrclam {
        /// The MRCLAM folder (Barcodes.dat, Landmark_Groundtruth.dat, RobotN_*.dat[.gz]).
        dir: PathBuf,
        /// Output scenario directory (created).
        #[arg(long)]
        out: PathBuf,
        /// Exchange the truth positions of two landmark subjects, as A,B (repeatable); data set
        /// 1 needs 11,17.
        #[arg(long = "fix-truth-swap", value_name = "A,B")]
        swaps: Vec<String>,
        /// Odometry translation error after --odometry-period seconds (m).
        #[arg(long, default_value_t = 0.03)]
        odometry_sigma_xy: f64,
        /// Odometry heading error after --odometry-period seconds (rad).
        #[arg(long, default_value_t = 0.04)]
        odometry_sigma_theta: f64,
        /// The period of the two odometry sigmas (s); variances scale with the elapsed time.
        #[arg(long, default_value_t = 5.0)]
        odometry_period: f64,
        /// Bearing sigma (rad).
        #[arg(long, default_value_t = 0.02)]
        bearing_sigma: f64,
        /// Range sigma as a fraction of the range.
        #[arg(long, default_value_t = 0.04)]
        range_sigma_per_metre: f64,
        /// Smallest range sigma (m).
        #[arg(long, default_value_t = 0.1)]
        range_sigma_min: f64,
        /// Drop a landmark from a robot's file if that robot saw it fewer times than this.
        #[arg(long, default_value_t = 3)]
        min_sightings: usize,
        /// Add poses so that consecutive poses are at most this many seconds apart.
        #[arg(long)]
        max_pose_gap: Option<f64>,
        /// Only the first this many seconds of the data set.
        #[arg(long)]
        duration: Option<f64>,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum Kind {
    Box,
    Hallway,
    Tracking,
    City,
}

impl From<Kind> for ScenarioKind {
    fn from(k: Kind) -> Self {
        match k {
            Kind::Box => ScenarioKind::Box,
            Kind::Hallway => ScenarioKind::Hallway,
            Kind::Tracking => ScenarioKind::Tracking,
            Kind::City => ScenarioKind::City,
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Method {
    /// The paper's method: contributed maps merged by SQP.
    Distributed,
    /// The naive approach: one graph with every measurement.
    Centralized,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Robust {
    /// Plain least squares.
    None,
    /// Huber: quadratic within the scale, linear beyond.
    Huber,
    /// Cauchy: redescending, for gross outliers.
    Cauchy,
    /// Graduated non-convexity with Geman-McClure: starts convex, ends robust.
    Gnc,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Init {
    /// The file's initial values (dead reckoning).
    File,
    /// Growing windows in time order.
    Incremental,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Backend {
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
    /// maps of long runs (city 16x2000, keyframes 50: 3.7 s against 96 s).
    Substitution,
}

/// An error with the exit code it maps to.
enum Failure {
    Input(String),
    Solver(String),
}

impl From<Slam2dError> for Failure {
    fn from(e: Slam2dError) -> Self {
        if e.is_solver_failure() { Failure::Solver(e.to_string()) } else { Failure::Input(e.to_string()) }
    }
}

fn write_file(path: &Path, text: &str) -> Result<(), Failure> {
    std::fs::write(path, text).map_err(|e| Failure::Input(format!("{}: {e}", path.display())))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if let Err(e) = factorgraph::set_threads(cli.threads) {
        eprintln!("error: {e}");
        return ExitCode::from(1);
    }
    let result = match cli.command {
        Command::Demo { svg, seed } => demo(&svg, seed),
        Command::Simulate {
            kind,
            seed,
            out,
            robots,
            steps,
            landmarks,
            range,
            fov,
            odometry_sigma,
            bearing_sigma,
            range_sigma,
            outliers,
        } => {
            let kind = ScenarioKind::from(kind);
            let d = SimParams::for_kind(kind);
            let p = SimParams {
                robots: robots.unwrap_or(d.robots),
                steps: steps.unwrap_or(d.steps),
                landmarks: landmarks.unwrap_or(d.landmarks),
                max_range: range.unwrap_or(d.max_range),
                fov_degrees: fov.unwrap_or(d.fov_degrees),
                odometry_sigma: odometry_sigma.unwrap_or(d.odometry_sigma),
                bearing_sigma: bearing_sigma.unwrap_or(d.bearing_sigma),
                range_sigma: range_sigma.unwrap_or(d.range_sigma),
                ..d
            };
            simulate_cmd(kind, &p, seed, outliers, &out)
        }
        Command::Solve {
            dir,
            method,
            backend,
            anchor,
            out,
            report,
            svg,
            feedback,
            export_graph,
            robust,
            robust_scale,
            init,
            window,
            reject_associations,
            keyframes,
        } => match robust_options(robust, robust_scale).and_then(|f| Ok((f, init_options(init, window)?))) {
            Ok((factors, init)) => solve_cmd(
                &dir,
                SolveChoices {
                    method,
                    backend,
                    anchor,
                    feedback,
                    factors,
                    init,
                    reject_associations,
                    keyframes,
                },
                export_graph.as_deref(),
                &out,
                report.as_deref(),
                svg.as_deref(),
            ),
            Err(e) => Err(e),
        },
        Command::Import(ImportCommand::Mrclam {
            dir,
            out,
            swaps,
            odometry_sigma_xy,
            odometry_sigma_theta,
            odometry_period,
            bearing_sigma,
            range_sigma_per_metre,
            range_sigma_min,
            min_sightings,
            max_pose_gap,
            duration,
        }) => parse_swaps(&swaps).and_then(|truth_swaps| {
            let options = slam2d::mrclam::MrclamOptions {
                odometry_sigma_xy,
                odometry_sigma_theta,
                odometry_period,
                bearing_sigma,
                range_sigma_per_metre,
                range_sigma_min,
                min_sightings,
                max_pose_gap,
                duration,
                truth_swaps,
                ..Default::default()
            };
            import_mrclam_cmd(&dir, &options, &out)
        }),
        Command::Score { dir, map } => score_cmd(&dir, &map),
        Command::Run {
            dir,
            radio_range,
            loss,
            duplicate,
            max_delay,
            failures,
            condense_every,
            seed,
            out,
            robust,
            robust_scale,
            keyframes,
            reject_associations,
            feedback,
            relinearise,
            held_segments,
            whole_maps,
            warm_start,
        } => robust_options(robust, robust_scale).and_then(|factors| {
            let model = RunModel {
                factors,
                keyframes: parse_keyframes(&keyframes)?,
                reject_associations,
                feedback,
                relinearise: relinearise.as_deref().map(parse_relinearise).transpose()?,
                held_segments,
                whole_maps,
                warm_start,
            };
            run_cmd(
                &dir,
                radio_range,
                loss,
                duplicate,
                max_delay,
                &failures,
                condense_every,
                seed,
                &model,
                &out,
            )
        }),
        Command::Plot { dir, maps, solve, title, out } => {
            plot_cmd(&dir, &maps, solve, title.as_deref(), &out)
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Input(m)) => {
            eprintln!("error: {m}");
            ExitCode::from(1)
        }
        Err(Failure::Solver(m)) => {
            eprintln!("solver failed: {m}");
            ExitCode::from(2)
        }
    }
}

fn simulate_cmd(
    kind: ScenarioKind,
    p: &SimParams,
    seed: u64,
    outliers: f64,
    out: &Path,
) -> Result<(), Failure> {
    let mut scenario = simulate(kind, p, seed)?;
    let wrong = if outliers > 0.0 {
        let last = scenario.robots.len() - 1;
        slam2d::sim::inject_wrong_associations(&mut scenario, last, outliers, seed)?
    } else {
        Vec::new()
    };
    let header = format!(
        "cfgslam simulate {} --seed {seed} --robots {} --steps {} --landmarks {} --range {} --fov {}",
        kind.name(),
        p.robots,
        p.steps,
        p.landmarks,
        p.max_range,
        p.fov_degrees
    );
    scenario.write(out, &header)?;
    if outliers > 0.0 {
        slam2d::sim::write_wrong_associations(out, &wrong)?;
        say!(
            "injected {} wrong associations (listed in {})",
            wrong.len(),
            slam2d::sim::WRONG_ASSOCIATIONS_FILE
        );
    }
    let measurements: usize = scenario.robots.iter().map(|r| r.measurements.len()).sum();
    say!(
        "wrote {} ({} robots, {} measurements) to {}",
        kind.name(),
        scenario.robots.len(),
        measurements,
        out.display()
    );
    Ok(())
}

fn parse_swaps(swaps: &[String]) -> Result<Vec<(u64, u64)>, Failure> {
    swaps
        .iter()
        .map(|s| {
            let parsed =
                s.split_once(',').and_then(|(a, b)| Some((a.trim().parse().ok()?, b.trim().parse().ok()?)));
            parsed.ok_or_else(|| {
                Failure::Input(format!("--fix-truth-swap expects A,B (two landmark ids), got {s:?}"))
            })
        })
        .collect()
}

fn import_mrclam_cmd(dir: &Path, options: &slam2d::mrclam::MrclamOptions, out: &Path) -> Result<(), Failure> {
    let import = slam2d::mrclam::import_mrclam(dir, options)?;
    let o = options;
    let header = format!(
        "cfgslam import mrclam {}: odometry sigma {} m / {} rad per {} s (variance linear in time), \
         bearing sigma {} rad, range sigma max({} r, {} m), min sightings {}{}",
        dir.display(),
        o.odometry_sigma_xy,
        o.odometry_sigma_theta,
        o.odometry_period,
        o.bearing_sigma,
        o.range_sigma_per_metre,
        o.range_sigma_min,
        o.min_sightings,
        if o.truth_swaps.is_empty() { String::new() } else { format!(", truth swaps {:?}", o.truth_swaps) }
    );
    import.scenario.write(out, &header)?;
    say!(
        "{:<8} {:>9} {:>8} {:>10} {:>8} {:>8} {:>8} {:>7} {:>7} {:>10}",
        "robot",
        "odometry",
        "repeats",
        "landmark",
        "robots",
        "unknown",
        "sparse",
        "poses",
        "truth",
        "landmarks"
    );
    for s in &import.stats {
        say!(
            "{:<8} {:>9} {:>8} {:>10} {:>8} {:>8} {:>8} {:>7} {:>7} {:>10}",
            s.name,
            s.odometry_records,
            s.repeated_odometry_times,
            s.landmark_measurements,
            s.robot_sightings,
            s.unknown_barcodes,
            s.sparse_landmark_measurements,
            s.poses,
            s.truth_poses,
            s.landmarks
        );
    }
    say!(
        "(landmark: BR lines kept; robots: sightings of robots, dropped; unknown: misread barcodes, dropped; \
         sparse: sightings of landmarks seen < {} times, dropped; truth: poses with Vicon truth)",
        o.min_sightings
    );
    for n in &import.notes {
        say!("note: {n}");
    }
    say!("wrote {} robots to {}", import.scenario.robots.len(), out.display());
    Ok(())
}

fn landmark_rmse(map: &GlobalMap, scenario: &Scenario) -> Option<f64> {
    scenario.truth_landmarks.as_ref().and_then(|t| aligned_error(&map.landmarks, t)).map(|s| s.rmse)
}

/// Estimated trajectories per robot, in a map's frame.
type Trajectories = BTreeMap<String, BTreeMap<u64, slam2d::Pose2>>;

/// A map to draw: its label, landmarks and base frames, landmark covariances, and estimated
/// trajectories.
struct LabeledMap {
    label: String,
    map: GlobalMap,
    covariances: BTreeMap<u64, nalgebra::Matrix2<f64>>,
    trajectories: Trajectories,
}

fn figure_for(scenario: &Scenario, title: &str, maps: &[LabeledMap]) -> Figure {
    let mut fig = Figure { title: title.to_string(), ..Figure::default() };
    let truth = scenario.truth_landmarks.clone().unwrap_or_default();
    fig.truth = truth.values().copied().collect();
    for (i, r) in scenario.robots.iter().enumerate() {
        if let Some(t) = scenario.truth_poses.get(&r.name)
            && t.len() > 1
        {
            fig.trajectories.push((
                format!("{} (true path)", r.name),
                i,
                t.values().map(|p| p.translation()).collect(),
            ));
        }
    }
    if scenario.shared.is_some() {
        fig.boxes = tracking_occluders();
    }
    for (mi, LabeledMap { label: name, map, covariances, trajectories }) in maps.iter().enumerate() {
        // Align onto the truth when there is one, so that maps in other frames overlay.
        let a = aligned_error(&map.landmarks, &truth)
            .map(|s| s.alignment)
            .unwrap_or_else(slam2d::Pose2::identity);
        let rot = a.rotation();
        let pts: Vec<svg::MarkedPoint> = map
            .landmarks
            .iter()
            .map(|(j, p)| (a.transform_from(p), covariances.get(j).map(|c| rot * c * rot.transpose())))
            .collect();
        fig.maps.push((name.clone(), mi, pts));
        if mi == 0 {
            for (bi, (robot, b)) in map.bases.iter().enumerate() {
                fig.bases.push((robot.clone(), bi, a.compose(b)));
            }
            for (robot, traj) in trajectories.iter().filter(|(_, t)| t.len() > 1) {
                let index = scenario.robots.iter().position(|r| &r.name == robot).unwrap_or(0);
                let pts = traj.values().map(|x| a.transform_from(&x.translation())).collect();
                fig.estimated.push((format!("{robot} (estimated path)"), index, pts));
            }
        }
    }
    fig
}

fn demo(svg_path: &Path, seed: u64) -> Result<(), Failure> {
    let kind = ScenarioKind::Box;
    let scenario = simulate(kind, &SimParams::for_kind(kind), seed)?;
    say!("cfgslam demo: the paper's box scenario (4 robots x 80 steps, 24 landmarks, seed {seed})\n");
    let t = Instant::now();
    let dist = solve_distributed(&scenario, &DistributedOptions::default())?;
    let dist_time = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let central = solve_centralized(&scenario, &CentralizedOptions::default())?;
    let central_time = t.elapsed().as_secs_f64();
    let truth = scenario.truth_landmarks.clone().unwrap_or_default();
    // Every robot gossips its slots and merges on its own (complete network, no faults here;
    // `cfgslam run` adds radio range, loss and failures).
    let gossip = run_scenario(&scenario, &AsyncOptions::default(), |_, _| {})?;
    say!("{:<8} {:>8} {:>12} {:>16} {:>12}", "robot", "slots", "landmarks", "map RMSE (mm)", "bytes sent");
    for (i, name) in gossip.robots.iter().enumerate() {
        let held = gossip.outcome.slots[i].len();
        let (landmarks, rmse) = match &gossip.finals[i] {
            Some(m) => (
                m.map.landmarks.len(),
                aligned_error(&m.map.landmarks, &truth).map_or(f64::NAN, |s| s.rmse * 1e3),
            ),
            None => (0, f64::NAN),
        };
        say!(
            "{:<8} {:>8} {:>12} {:>16.1} {:>12}",
            name,
            format!("{held}/{}", gossip.robots.len()),
            landmarks,
            rmse,
            gossip.outcome.nodes[i].0.bytes_sent
        );
    }
    say!(
        "gossip: {} bytes sent in all ({} messages); the naive approach would send {} bytes; all global maps {}",
        gossip.bytes_sent(),
        gossip.outcome.nodes.iter().map(|(s, _)| s.messages_sent).sum::<u64>(),
        gossip.naive_bytes,
        if gossip.disagreement == 0.0 { "identical" } else { "differ" }
    );
    let rd = landmark_rmse(&dist.merged.map, &scenario).unwrap_or(f64::NAN) * 1e3;
    let rc = landmark_rmse(&central.map, &scenario).unwrap_or(f64::NAN) * 1e3;
    let (max, _, _) = slam2d::score::raw_difference(&dist.merged.map.landmarks, &central.map.landmarks);
    say!();
    say!(
        "distributed (paper's method): landmark RMSE {rd:.1} mm, {} SQP iterations, {dist_time:.2} s",
        dist.merged.report.iterations.len()
    );
    say!(
        "centralized (naive approach): landmark RMSE {rc:.1} mm, {} LM iterations, {central_time:.2} s",
        central.report.iterations.len()
    );
    say!("largest landmark difference between the two: {:.2} mm", max * 1e3);
    say!(
        "one contributed map per robot: {} bytes in all; raw measurements: {} bytes ({:.2}x)",
        dist.contributed_bytes(),
        dist.raw_bytes(),
        dist.contributed_bytes() as f64 / dist.raw_bytes().max(1) as f64
    );
    let fig = figure_for(
        &scenario,
        &format!("box scenario, seed {seed}: landmark RMSE distributed {rd:.1} mm, centralized {rc:.1} mm"),
        &[
            LabeledMap {
                label: "distributed global map (paper's method), 95% ellipses".into(),
                map: dist.merged.map.clone(),
                covariances: dist.merged.covariances.clone(),
                trajectories: dist.trajectories(),
            },
            LabeledMap {
                label: "centralized (naive approach)".into(),
                map: central.map.clone(),
                covariances: BTreeMap::new(),
                trajectories: BTreeMap::new(),
            },
        ],
    );
    write_file(svg_path, &fig.render())?;
    say!("wrote {}", svg_path.display());
    Ok(())
}

/// The solve command's choices of method and model.
struct SolveChoices {
    method: Method,
    backend: Backend,
    anchor: Option<String>,
    feedback: usize,
    factors: slam2d::graph::FactorOptions,
    init: Initialisation,
    reject_associations: bool,
    keyframes: String,
}

fn robust_options(robust: Robust, scale: Option<f64>) -> Result<slam2d::graph::FactorOptions, Failure> {
    let scale = scale.unwrap_or(if robust == Robust::Gnc { 3.0 } else { 1.0 });
    if !(scale.is_finite() && scale > 0.0) {
        return Err(Failure::Input(format!("--robust-scale must be positive, got {scale}")));
    }
    let (robust, gnc) = match robust {
        Robust::None => (None, None),
        Robust::Huber => (Some(factorgraph::RobustKernel::Huber { k: scale }), None),
        Robust::Cauchy => (Some(factorgraph::RobustKernel::Cauchy { k: scale }), None),
        Robust::Gnc => (None, Some(scale)),
    };
    Ok(slam2d::graph::FactorOptions { robust, gnc })
}

/// Above this many times its degrees of freedom in (twice the) error, a solve without robust
/// kernels is most likely in a wrong basin: a χ² draw with ν degrees of freedom is ν ± √(2ν), and
/// city 2 x 8000 from dead reckoning ends at 10.1 against 1.00 from the incremental estimate.
const WRONG_BASIN_PER_DOF: f64 = 3.0;

/// Warns on stderr when `fit` says that `what` (a solve) most likely stopped in a wrong basin.
fn warn_wrong_basin(
    what: &str,
    fit: &slam2d::graph::Fit,
    factors: &slam2d::graph::FactorOptions,
    init: &Initialisation,
) {
    let per_dof = fit.normalised();
    if factors.kernel().is_none() && per_dof > WRONG_BASIN_PER_DOF {
        let advice = match init {
            Initialisation::FromFile => "try --init incremental; with outliers in the data, --robust",
            Initialisation::Incremental(_) => {
                "the noise models may be too tight, or the data hold outliers (--robust)"
            }
        };
        eprintln!(
            "warning: {what} ended with twice its error {per_dof:.2} times its degrees of freedom ({}), \
             where about 1 is expected: it may have stopped in a wrong basin; {advice}",
            fit.dof
        );
    }
}

/// [`warn_wrong_basin`] for every robot's local solve.
fn warn_local_basins(
    condensations: &[slam2d::distributed::Condensation],
    factors: &slam2d::graph::FactorOptions,
    init: &Initialisation,
) {
    for c in condensations {
        warn_wrong_basin(&format!("robot {}'s local solve", c.map.robot), &c.fit, factors, init);
    }
}

fn init_options(init: Init, window: usize) -> Result<Initialisation, Failure> {
    match init {
        Init::File => Ok(Initialisation::FromFile),
        Init::Incremental if window == 0 => Err(Failure::Input("--window must be at least 1".into())),
        Init::Incremental => {
            Ok(Initialisation::Incremental(IncrementalOptions { window, ..Default::default() }))
        }
    }
}

fn parse_keyframes(text: &str) -> Result<slam2d::distributed::Keyframes, Failure> {
    use slam2d::distributed::Keyframes;
    match text {
        "none" => Ok(Keyframes::None),
        "auto" => Ok(Keyframes::Auto),
        n => match n.parse::<usize>() {
            Ok(n) if n > 0 => Ok(Keyframes::Every(n)),
            _ => {
                Err(Failure::Input(format!("--keyframes expects none, auto or a positive number, got {n:?}")))
            }
        },
    }
}

/// The model choices of an asynchronous run.
struct RunModel {
    factors: slam2d::graph::FactorOptions,
    keyframes: slam2d::distributed::Keyframes,
    reject_associations: bool,
    feedback: usize,
    relinearise: Option<slam2d::distributed::Relinearise>,
    held_segments: usize,
    whole_maps: bool,
    warm_start: bool,
}

/// `--relinearise METRES,RADIANS|never`.
fn parse_relinearise(text: &str) -> Result<slam2d::distributed::Relinearise, Failure> {
    if text.trim() == "never" {
        return Ok(slam2d::distributed::Relinearise::never());
    }
    let bad = || {
        Failure::Input(format!(
            "--relinearise expects METRES,RADIANS with two positive numbers (e.g. 0.05,0.005) or \
             never, got {text:?}"
        ))
    };
    let (t, r) = text.split_once(',').ok_or_else(bad)?;
    let (translation, rotation): (f64, f64) =
        (t.trim().parse().map_err(|_| bad())?, r.trim().parse().map_err(|_| bad())?);
    if !(translation.is_finite() && translation > 0.0 && rotation.is_finite() && rotation > 0.0) {
        return Err(bad());
    }
    Ok(slam2d::distributed::Relinearise { translation, rotation })
}

fn robust_name(f: &slam2d::graph::FactorOptions) -> String {
    match (f.gnc, f.robust) {
        (Some(k), _) => format!("gnc (Geman-McClure, k = {k})"),
        (None, Some(kernel)) => format!("{kernel:?}"),
        (None, None) => "none".into(),
    }
}

fn init_name(i: &Initialisation) -> String {
    match i {
        Initialisation::FromFile => "file".into(),
        Initialisation::Incremental(o) => format!("incremental (window {})", o.window),
    }
}

fn solve_cmd(
    dir: &Path,
    choices: SolveChoices,
    export_graph: Option<&Path>,
    out: &Path,
    report_path: Option<&Path>,
    svg_path: Option<&Path>,
) -> Result<(), Failure> {
    let SolveChoices { method, backend, anchor, feedback, factors, init, reject_associations, keyframes } =
        choices;
    let keyframes = parse_keyframes(&keyframes)?;
    if method == Method::Centralized && keyframes != slam2d::distributed::Keyframes::None {
        return Err(Failure::Input("--keyframes applies to --method distributed only".into()));
    }
    let scenario = Scenario::load(dir)?;
    if let Some(a) = &anchor {
        scenario.robot(a)?;
    }
    if backend == Backend::Substitution && (feedback > 0 || reject_associations) {
        return Err(Failure::Input(
            "--backend substitution takes neither --feedback nor --reject-associations".into(),
        ));
    }
    if method == Method::Centralized && backend != Backend::Direct {
        return Err(Failure::Input("--backend applies to --method distributed only".into()));
    }
    if method == Method::Centralized && feedback > 0 {
        return Err(Failure::Input("--feedback applies to --method distributed only".into()));
    }
    if method == Method::Centralized && reject_associations {
        return Err(Failure::Input("--reject-associations applies to --method distributed only".into()));
    }
    let raw_bytes: usize = scenario.raw_floats() * 8;
    if let Some(p) = export_graph {
        slam2d::centralized::export_global_graph(&scenario, p)?;
    }
    let start = Instant::now();
    let (map, covariances, trajectories, report) = match method {
        Method::Centralized => {
            let s = solve_centralized(
                &scenario,
                &CentralizedOptions {
                    anchor: anchor.clone(),
                    factors,
                    init: init.clone(),
                    ..Default::default()
                },
            )?;
            let report = json!({
                "method": "centralized",
                "backend": "levenberg-marquardt (sparse cholesky)",
                "status": format!("{:?}", s.report.status),
                "iterations": s.report.iterations.len(),
                "initial_error": s.report.initial_error,
                "final_error": s.report.final_error,
                "gradient_norm": s.gradient_norm,
                "optimize_seconds": s.optimize_seconds,
                "constraint_violation": 0.0,
                "raw_measurement_bytes": raw_bytes,
                "unplaced_robots": s.unplaced,
                "robust": robust_name(&factors),
                "init": init_name(&init),
                "error_per_dof": s.fit.normalised(),
            });
            warn_wrong_basin("the centralized solve", &s.fit, &factors, &init);
            (s.map, BTreeMap::new(), s.trajectories, report)
        }
        Method::Distributed if backend == Backend::Substitution => {
            let local = slam2d::distributed::LocalOptions {
                factors,
                init: init.clone(),
                partition: slam2d::distributed::Partition { keyframes, ..Default::default() },
                ..Default::default()
            };
            let condensations: Vec<slam2d::distributed::Condensation> = scenario
                .robots
                .iter()
                .map(|r| slam2d::distributed::condense(r, 1, &local))
                .collect::<Result<_, _>>()?;
            warn_local_basins(&condensations, &factors, &init);
            let maps: Vec<slam2d::ContributedMap> = condensations.iter().map(|c| c.map.clone()).collect();
            let merge_options = slam2d::MergeOptions {
                anchor: anchor.clone(),
                shared_frame: scenario.robots.first().map(|r| r.name.clone()),
                ..Default::default()
            };
            let started = Instant::now();
            let map = slam2d::distributed::merge_by_substitution(
                &maps,
                scenario.shared.as_ref(),
                &merge_options,
                0.0,
            )?;
            let report = json!({
                "method": "distributed",
                "backend": "substitution",
                "contributed_map_bytes": maps.iter().map(|m| m.size_bytes()).sum::<usize>(),
                "raw_measurement_bytes": raw_bytes,
                "condensation_seconds": condensations.iter().map(|c| c.seconds).collect::<Vec<_>>(),
                "merge_seconds": started.elapsed().as_secs_f64(),
                "robust": robust_name(&factors),
                "init": init_name(&init),
                "keyframes": format!("{keyframes:?}"),
                "contributed_map_floats": maps.iter().map(|m| m.floats()).sum::<usize>(),
                "raw_measurement_floats": condensations.iter().map(|c| c.raw_floats).sum::<usize>(),
            });
            let trajectories = slam2d::distributed::placed_trajectories(&condensations, &map);
            (map, BTreeMap::new(), trajectories, report)
        }
        Method::Distributed => {
            let mut options =
                DistributedOptions { feedback_rounds: feedback, ..DistributedOptions::default() };
            options.local.factors = factors;
            options.local.init = init.clone();
            options.merge.anchor = anchor.clone();
            if reject_associations {
                options.merge.reject_associations = Some(slam2d::distributed::association_threshold(1e-6));
            }
            options.local.partition.keyframes = keyframes;
            options.merge.sqp.backend = match backend {
                Backend::Clarabel => sqp::QpBackend::Clarabel,
                Backend::Explicit => sqp::QpBackend::ExplicitSubstitution,
                _ => sqp::QpBackend::DirectElimination,
            };
            let d = solve_distributed(&scenario, &options)?;
            warn_local_basins(&d.condensations, &factors, &init);
            let r = &d.merged.report;
            let report = json!({
                "method": "distributed",
                "backend": match backend {
                    Backend::Clarabel => "clarabel",
                    Backend::Explicit => "explicit-substitution",
                    _ => "direct-elimination",
                },
                "status": format!("{:?}", r.status),
                "iterations": r.iterations.len(),
                "final_error": r.objective / 2.0,
                "constraint_violation": r.constraint_violation,
                "stationarity": r.stationarity,
                "contributed_map_bytes": d.contributed_bytes(),
                "raw_measurement_bytes": raw_bytes,
                "condensation_seconds": d.condensations.iter().map(|c| c.seconds).collect::<Vec<_>>(),
                "merge_seconds": d.merged.seconds,
                "excluded_robots": d.merged.excluded,
                "robust": robust_name(&factors),
                "init": init_name(&init),
                "feedback_rounds": feedback,
                "rejected_associations": d.merged.rejected.iter().map(|t| json!({
                    "robot": t.robot, "landmark": t.landmark, "d2": t.d2, "chi2_drop": t.drop,
                })).collect::<Vec<_>>(),
                "merges": d.merged.merges,
                "keyframes": format!("{keyframes:?}"),
                "contributed_map_floats": d.condensations.iter().map(|c| c.map.floats()).sum::<usize>(),
                "raw_measurement_floats": d.condensations.iter().map(|c| c.raw_floats).sum::<usize>(),
            });
            let mut report = report;
            if let Some(wrong) = slam2d::sim::read_wrong_associations(dir)? {
                let truth: std::collections::BTreeSet<(String, u64)> =
                    wrong.iter().map(|w| (w.robot.clone(), w.written)).collect();
                let found: std::collections::BTreeSet<(String, u64)> =
                    d.merged.rejected.iter().map(|t| (t.robot.clone(), t.landmark)).collect();
                let hits = found.intersection(&truth).count();
                report["association_precision"] =
                    json!(if found.is_empty() { 1.0 } else { hits as f64 / found.len() as f64 });
                report["association_recall"] =
                    json!(if truth.is_empty() { 1.0 } else { hits as f64 / truth.len() as f64 });
                say!(
                    "wrong associations: {} injected, {} released, {} of them right",
                    truth.len(),
                    found.len(),
                    hits
                );
            }
            let trajectories = d.trajectories();
            (d.merged.map, d.merged.covariances, trajectories, report)
        }
    };
    let seconds = start.elapsed().as_secs_f64();
    write_map(
        out,
        &map,
        &format!(
            "cfgslam solve {} --method {}",
            dir.display(),
            if method == Method::Centralized { "centralized" } else { "distributed" }
        ),
    )?;
    let rmse = landmark_rmse(&map, &scenario);
    let mut report = report;
    report["solve_seconds"] = json!(seconds);
    report["landmarks"] = json!(map.landmarks.len());
    if let Some(r) = rmse {
        report["landmark_rmse"] = json!(r);
    }
    say!(
        "{}: {} landmarks, {} base frames, {:.3} s{}; wrote {}",
        report["method"].as_str().unwrap_or(""),
        map.landmarks.len(),
        map.bases.len(),
        seconds,
        rmse.map(|r| format!(", landmark RMSE {:.1} mm", r * 1e3)).unwrap_or_default(),
        out.display()
    );
    if let Some(p) = report_path {
        write_file(p, &format!("{report:#}\n"))?;
    }
    if let Some(p) = svg_path {
        let fig = figure_for(
            &scenario,
            &format!("{}: {}", dir.display(), report["method"].as_str().unwrap_or("")),
            &[LabeledMap { label: "global map, 95% ellipses".into(), map, covariances, trajectories }],
        );
        write_file(p, &fig.render())?;
    }
    Ok(())
}

fn score_cmd(dir: &Path, map_path: &Path) -> Result<(), Failure> {
    let scenario = Scenario::load(dir)?;
    let map = read_map(map_path)?;
    let truth = scenario.truth_landmarks.as_ref().ok_or_else(|| {
        Failure::Input(format!("{}: no truth_landmarks.g2o to score against", dir.display()))
    })?;
    let s = aligned_error(&map.landmarks, truth).ok_or_else(|| {
        Failure::Input(format!("{}: fewer than two landmarks in common with the truth", map_path.display()))
    })?;
    say!(
        "landmarks: RMSE {:.6} m, max {:.6} m over {} landmarks (after SE(2) alignment)",
        s.rmse,
        s.max,
        s.count
    );
    // Base frames against the truth of each robot's FIX pose, in the same alignment.
    let mut from = BTreeMap::new();
    let mut to = BTreeMap::new();
    for (i, r) in scenario.robots.iter().enumerate() {
        if let (Some(b), Some(t)) =
            (map.bases.get(&r.name), scenario.truth_poses.get(&r.name).and_then(|t| t.get(&r.fix)))
        {
            from.insert(i, b.compose(&r.poses[&r.fix]).translation());
            to.insert(i, t.translation());
        }
    }
    if let Some(p) = aligned_error(&from, &to) {
        say!("base frames: RMSE {:.6} m over {} robots (ATE of each robot's fixed pose)", p.rmse, p.count);
    }
    Ok(())
}

fn plot_cmd(
    dir: &Path,
    maps: &[PathBuf],
    solve: Option<Method>,
    title: Option<&str>,
    out: &Path,
) -> Result<(), Failure> {
    let scenario = Scenario::load(dir)?;
    let mut loaded = Vec::new();
    match solve {
        Some(Method::Distributed) => {
            let d = solve_distributed(&scenario, &DistributedOptions::default())?;
            let trajectories = d.trajectories();
            loaded.push(LabeledMap {
                label: "distributed (solved now), 95% ellipses".into(),
                map: d.merged.map,
                covariances: d.merged.covariances,
                trajectories,
            });
        }
        Some(Method::Centralized) => {
            let c = solve_centralized(&scenario, &CentralizedOptions::default())?;
            loaded.push(LabeledMap {
                label: "centralized (solved now)".into(),
                map: c.map,
                covariances: BTreeMap::new(),
                trajectories: c.trajectories,
            });
        }
        None => {}
    }
    for m in maps {
        loaded.push(LabeledMap {
            label: m.file_stem().map_or_else(|| m.display().to_string(), |f| f.to_string_lossy().to_string()),
            map: read_map(m)?,
            covariances: BTreeMap::new(),
            trajectories: BTreeMap::new(),
        });
    }
    let fig =
        figure_for(&scenario, &title.map_or_else(|| dir.display().to_string(), str::to_string), &loaded);
    write_file(out, &fig.render())?;
    say!("wrote {}", out.display());
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn run_cmd(
    dir: &Path,
    radio_range: Option<f64>,
    loss: f64,
    duplicate: f64,
    max_delay: u64,
    failures: &[String],
    condense_every: u64,
    seed: u64,
    model: &RunModel,
    out: &Path,
) -> Result<(), Failure> {
    let scenario = Scenario::load(dir)?;
    for (name, p) in [("--loss", loss), ("--duplicate", duplicate)] {
        if !(0.0..1.0).contains(&p) {
            return Err(Failure::Input(format!("{name} must be in [0, 1), got {p}")));
        }
    }
    if radio_range.is_some_and(|r| r.is_nan() || r <= 0.0) {
        return Err(Failure::Input("--radio-range must be positive".into()));
    }
    if condense_every == 0 || max_delay == 0 {
        return Err(Failure::Input("--condense-every and --max-delay must be at least 1".into()));
    }
    let mut fail = Vec::new();
    for f in failures {
        let (name, step) =
            f.split_once('@').ok_or_else(|| Failure::Input(format!("--fail {f:?}: expected NAME@STEP")))?;
        let step: u64 = step
            .parse()
            .map_err(|_| Failure::Input(format!("--fail {f:?}: STEP must be a non-negative integer")))?;
        scenario.robot(name)?;
        fail.push((name.to_string(), step));
    }
    let mut options = AsyncOptions {
        radio_range,
        faults: comms::sim::Faults { loss, duplicate, min_delay: 1, max_delay, seed },
        failures: fail,
        condense_every,
        feedback_rounds: model.feedback,
        ..AsyncOptions::default()
    };
    options.local.factors = model.factors;
    options.local.partition.keyframes = model.keyframes;
    options.local.relinearise = model.relinearise;
    options.local.held_segments = model.held_segments;
    options.local.warm_start = model.warm_start;
    if model.held_segments > 0 && model.keyframes == slam2d::distributed::Keyframes::None {
        return Err(Failure::Input("--held-segments needs --keyframes N or auto".into()));
    }
    if model.whole_maps {
        options.protocol.delta_history = 0;
    }
    if model.reject_associations {
        options.merge.reject_associations = Some(slam2d::distributed::association_threshold(1e-6));
    }
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:40}] step {pos}/{len} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let started = Instant::now();
    // Without a terminal the bar is hidden: a line on stderr at every tenth of the mission.
    let plain = bar.is_hidden();
    let mut tenths = 0;
    let run = run_scenario(&scenario, &options, |t, steps| {
        bar.set_length(steps);
        bar.set_position(t);
        if t >= steps {
            bar.set_message("settling");
        }
        if plain && steps > 0 && t * 10 >= (tenths + 1) * steps {
            tenths = t * 10 / steps;
            eprintln!("step {t}/{steps}, {:.0} s", started.elapsed().as_secs_f64());
        }
    })?;
    bar.finish_and_clear();
    std::fs::create_dir_all(out).map_err(|e| Failure::Input(format!("{}: {e}", out.display())))?;
    let truth = scenario.truth_landmarks.clone().unwrap_or_default();
    let mut robots = Vec::new();
    for (i, name) in run.robots.iter().enumerate() {
        let (stats, alive) = &run.outcome.nodes[i];
        let rmse =
            run.finals[i].as_ref().and_then(|m| aligned_error(&m.map.landmarks, &truth)).map(|s| s.rmse);
        if let Some(m) = &run.finals[i] {
            write_map(
                &out.join(format!("map_{name}.g2o")),
                &m.map,
                &format!("cfgslam run {}: global map of robot {name}", dir.display()),
            )?;
        }
        say!(
            "{name:<8} {} slots {:>3}  RMSE {:>8}  sent {:>10} B  received {:>10} B",
            if *alive { "alive " } else { "failed" },
            run.outcome.slots[i].len(),
            rmse.map_or("-".to_string(), |r| format!("{:.1} mm", r * 1e3)),
            stats.bytes_sent,
            stats.bytes_received
        );
        robots.push(json!({
            "name": name,
            "alive": alive,
            "slots": run.outcome.slots[i],
            "final_landmark_rmse": rmse,
            "stats": stats,
            "timeline": run.timelines[i],
        }));
    }
    say!(
        "{} after {} settle ticks; survivors' maps {}; {} bytes sent in all ({} maps as deltas), naive approach {} bytes; {:.1} s",
        if run.outcome.converged { "converged" } else { "did NOT converge" },
        run.outcome.settle_ticks,
        if run.disagreement == 0.0 {
            "identical".to_string()
        } else {
            format!("differ by up to {:.2e} m", run.disagreement)
        },
        run.bytes_sent(),
        run.outcome.nodes.iter().map(|(s, _)| s.deltas_sent).sum::<u64>(),
        run.naive_bytes,
        started.elapsed().as_secs_f64()
    );
    if run.retries > 0 {
        say!(
            "{} condensations reached an optimum their previous fit did not admit (a wrong basin) and were \
             solved from the other start too",
            run.retries
        );
    }
    let timeline = json!({
        "scenario": dir.display().to_string(),
        "converged": run.outcome.converged,
        "settle_ticks": run.outcome.settle_ticks,
        "disagreement_m": run.disagreement,
        "bytes_sent": run.bytes_sent(),
        "naive_bytes": run.naive_bytes,
        "retried_condensations": run.retries,
        "condense_failures": run.condense_failures,
        "network": {
            "sent": run.outcome.network.sent,
            "delivered": run.outcome.network.delivered,
            "lost": run.outcome.network.lost,
            "unreachable": run.outcome.network.unreachable,
            "duplicated": run.outcome.network.duplicated,
        },
        "robots": robots,
    });
    write_file(&out.join("timeline.json"), &format!("{timeline:#}\n"))?;
    Ok(())
}
