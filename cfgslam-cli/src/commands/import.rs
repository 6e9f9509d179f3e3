//! `cfgslam import`: real data sets converted into scenario directories (docs/FORMAT.md).

use super::CliError;
use super::read_file;
use clap::{Args, Subcommand};
use slam2d::import::mrclam::{MrclamOptions, TruthSwap, import_mrclam};
use slam2d::import::{
    Chain, DLR_MISASSOCIATED, DlrOptions, VictoriaParkOptions, parse_dlr, parse_dlr_reference, parse_g2o,
    parse_victoria_park, split_by_reference, with_reference,
};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The data sets `cfgslam import` reads.
#[derive(Subcommand)]
pub enum ImportCommand {
    /// A UTIAS MRCLAM folder (plain or gzipped files): one pose per camera image with landmarks,
    /// exact unicycle integration of the held velocity commands, odometry noise growing with the
    /// elapsed time, range sigma growing with the range; robot sightings and misread barcodes
    /// dropped and counted; Vicon truth interpolated at the pose times.
    #[command(
        after_help = "Examples:\n  cfgslam import mrclam DATA/mrclam6 --out /tmp/mrclam6\n  cfgslam import mrclam DATA/mrclam1 --fix-truth-swap 11,17 --out /tmp/mrclam1"
    )]
    Mrclam(MrclamArgs),
    /// Victoria Park (the iSAM/GTSAM `victoria_park.txt`), one vehicle cut into K robots: each
    /// segment of consecutive poses re-based at its first pose, the odometry between segments
    /// dropped, landmark ids global. Sightings read as GTSAM's load2D reads them (bearing-range,
    /// sigma_b = sqrt(c/10), sigma_r = sqrt(c)) unless --cartesian.
    #[command(
        name = "victoria-park",
        after_help = "Examples:\n  cfgslam import victoria-park DATA/victoria_park/victoria_park.txt --robots 4 --out /tmp/vp4\n  cfgslam solve /tmp/vp4 --out vp4.g2o"
    )]
    VictoriaPark(VictoriaParkArgs),
    /// The DLR Spatial Cognition data set (its `.circles` file), one vehicle cut into K robots as
    /// for victoria-park; sightings as points with their covariances; the data set's reference
    /// trajectory (an estimate, not measured truth) written as `truth_<NAME>.g2o`.
    #[command(
        after_help = "Examples:\n  cfgslam import dlr DATA/dlr_spatial_cognition/map.circles.txt --robots 4 --out /tmp/dlr4\n  cfgslam import dlr DATA/dlr_spatial_cognition/map.circles.txt --drop-misassociated --out /tmp/dlr1\n  cfgslam import dlr DATA/dlr_spatial_cognition/map.circles.txt --robots 4 --split-ids 0.5 --out /tmp/dlr4s"
    )]
    Dlr(DlrArgs),
    /// A plain g2o 2D pose graph (VERTEX_SE2 and EDGE_SE2, or TORO's VERTEX2 and EDGE2; FIX) as
    /// a one-robot scenario; a file without vertex lines starts from the composed odometry
    /// chain. Solve it with --method centralized: a pose graph has no landmarks to share.
    #[command(
        after_help = "Examples:\n  cfgslam import g2o DATA/pose_graphs_2d/intel.g2o --out /tmp/intel\n  cfgslam solve /tmp/intel --method centralized --trajectories /tmp/intel-poses --out /tmp/intel.g2o"
    )]
    G2o(G2oArgs),
}

/// Arguments of `cfgslam import g2o`.
#[derive(Args)]
pub struct G2oArgs {
    /// The g2o file.
    file: PathBuf,
    /// Output scenario directory (created).
    #[arg(long)]
    out: PathBuf,
    /// The robot's name (default: the file's stem, its other characters turned into '_').
    #[arg(long)]
    name: Option<String>,
}

/// The input file, the output directory and the cut of the single-vehicle importers.
#[derive(Args)]
pub struct CutArgs {
    /// The data file (victoria-park: ODOMETRY and LANDMARK lines; dlr: STEP and LANDMARK_C).
    file: PathBuf,
    /// Output scenario directory (created).
    #[arg(long)]
    out: PathBuf,
    /// Robots: consecutive segments of (nearly) equal pose counts.
    #[arg(long, default_value_t = 1)]
    robots: usize,
}

/// Arguments of `cfgslam import victoria-park`.
#[derive(Args)]
pub struct VictoriaParkArgs {
    #[command(flatten)]
    cut: CutArgs,
    /// Sightings as points with the file's covariance (EDGE_SE2_XY), not GTSAM's bearing-range
    /// reading.
    #[arg(long)]
    cartesian: bool,
}

/// Arguments of `cfgslam import dlr`.
#[derive(Args)]
pub struct DlrArgs {
    #[command(flatten)]
    cut: CutArgs,
    /// The reference trajectory (`[x, y, theta, ...]` per pose); default: truth.txt beside FILE,
    /// if present.
    #[arg(long)]
    reference: Option<PathBuf>,
    /// Drop the sightings of these landmark ids (comma-separated).
    #[arg(long, value_delimiter = ',', value_name = "ID,..")]
    drop_landmarks: Vec<u64>,
    /// Drop the eight ids the data set's README lists with association errors
    /// (179, 331, 191, 310, 22, 27, 186, 217).
    #[arg(long)]
    drop_misassociated: bool,
    /// Split every id whose sightings, placed by the reference trajectory, fall more than this
    /// many metres apart (the README's criterion is 0.5): each cluster but the largest gets a
    /// new id. Borrows the reference's association; needs the reference.
    #[arg(long, value_name = "METRES", conflicts_with = "drop_misassociated")]
    split_ids: Option<f64>,
}

/// Arguments of `cfgslam import mrclam`.
#[derive(Args)]
pub struct MrclamArgs {
    /// The MRCLAM folder (Barcodes.dat, Landmark_Groundtruth.dat, RobotN_*.dat[.gz]).
    dir: PathBuf,
    /// Output scenario directory (created).
    #[arg(long)]
    out: PathBuf,
    /// Exchange the truth positions of two landmark subjects, as A,B (repeatable); data set
    /// 1 needs 11,17.
    #[arg(long = "fix-truth-swap", value_name = "A,B")]
    swaps: Vec<TruthSwap>,
    /// Odometry translation error after --odometry-period seconds (m).
    #[arg(long, default_value_t = MrclamOptions::default().odometry_sigma_xy)]
    odometry_sigma_xy: f64,
    /// Odometry heading error after --odometry-period seconds (rad).
    #[arg(long, default_value_t = MrclamOptions::default().odometry_sigma_theta)]
    odometry_sigma_theta: f64,
    /// The period of the two odometry sigmas (s); variances scale with the elapsed time.
    #[arg(long, default_value_t = MrclamOptions::default().odometry_period)]
    odometry_period: f64,
    /// Bearing sigma (rad).
    #[arg(long, default_value_t = MrclamOptions::default().bearing_sigma)]
    bearing_sigma: f64,
    /// Range sigma as a fraction of the range.
    #[arg(long, default_value_t = MrclamOptions::default().range_sigma_per_metre)]
    range_sigma_per_metre: f64,
    /// Smallest range sigma (m).
    #[arg(long, default_value_t = MrclamOptions::default().range_sigma_min)]
    range_sigma_min: f64,
    /// Drop a landmark from a robot's file if that robot saw it fewer times than this.
    #[arg(long, default_value_t = MrclamOptions::default().min_sightings)]
    min_sightings: usize,
    /// Add poses so that consecutive poses are at most this many seconds apart.
    #[arg(long)]
    max_pose_gap: Option<f64>,
    /// Only the first this many seconds of the data set.
    #[arg(long)]
    duration: Option<f64>,
}

/// Converts the data set.
pub fn exec(command: ImportCommand) -> Result<(), CliError> {
    match command {
        ImportCommand::Mrclam(args) => mrclam(args),
        ImportCommand::VictoriaPark(args) => victoria_park(args),
        ImportCommand::Dlr(args) => dlr(args),
        ImportCommand::G2o(args) => g2o(args),
    }
}

fn g2o(args: G2oArgs) -> Result<(), CliError> {
    let text = read_file(&args.file)?;
    let name = args.name.clone().unwrap_or_else(|| {
        let stem = args.file.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        let name: String = stem
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' })
            .take(64)
            .collect();
        if name.is_empty() { "graph".into() } else { name }
    });
    let graph = parse_g2o(&args.file, &text, &name)?;
    let start = if graph.composed { "composed along the odometry chain" } else { "from its vertices" };
    let header = format!("cfgslam import g2o {}: initial values {start}", args.file.display());
    say!(
        "robot {name}: {} poses, {} edges ({} between consecutive ids, {} others), initial values {start}, FIX {}",
        graph.robot.poses.len(),
        graph.chain_edges + graph.other_edges,
        graph.chain_edges,
        graph.other_edges,
        graph.robot.fix
    );
    graph.into_scenario().write(&args.out, &header)?;
    say!(
        "wrote {}; solve it with: cfgslam solve {} --method centralized --out MAP",
        args.out.display(),
        args.out.display()
    );
    Ok(())
}

fn victoria_park(args: VictoriaParkArgs) -> Result<(), CliError> {
    let cut = &args.cut;
    let text = read_file(&cut.file)?;
    let chain = parse_victoria_park(&cut.file, &text, VictoriaParkOptions { cartesian: args.cartesian })?;
    let reading = if args.cartesian {
        "sightings as points with the file's covariance"
    } else {
        "sightings as bearing-range, sigma_b = sqrt(c/10), sigma_r = sqrt(c) (GTSAM's load2D)"
    };
    let header = format!(
        "cfgslam import victoria-park {} --robots {}: {reading}; segments re-based at their first pose, \
         the odometry between them dropped",
        cut.file.display(),
        cut.robots
    );
    write_split(&chain, cut.robots, &cut.out, &header)
}

fn dlr(args: DlrArgs) -> Result<(), CliError> {
    let cut = &args.cut;
    let text = read_file(&cut.file)?;
    let mut drop: BTreeSet<u64> = args.drop_landmarks.iter().copied().collect();
    if args.drop_misassociated {
        drop.extend(DLR_MISASSOCIATED);
    }
    let mut chain = parse_dlr(&cut.file, &text, &DlrOptions { drop_landmarks: drop.clone() })?;
    let beside = cut.file.with_file_name("truth.txt");
    let reference = args.reference.clone().or_else(|| beside.exists().then(|| beside.clone()));
    if let Some(path) = &reference {
        let poses = parse_dlr_reference(path, &read_file(path)?)?;
        chain = with_reference(chain, path, poses)?;
        say!("reference trajectory {} (the data set's own estimate, not measured truth)", path.display());
    }
    let mut split = String::new();
    if let Some(radius) = args.split_ids {
        if reference.is_none() {
            return Err(CliError::Input(format!(
                "--split-ids places the sightings by the reference trajectory: there is no {} (give --reference)",
                beside.display()
            )));
        }
        let ids = split_by_reference(&mut chain, radius)?;
        for s in &ids {
            let moved: Vec<String> = s.moved.iter().map(|(id, n)| format!("{n} to {id}")).collect();
            say!("landmark {} split: {} sightings kept, {}", s.id, s.kept, moved.join(", "));
        }
        split = format!(
            ", ids split at {radius} m by the reference: {:?}",
            ids.iter().map(|s| s.id).collect::<Vec<_>>()
        );
    }
    let header = format!(
        "cfgslam import dlr {} --robots {}: sightings as points with their covariances{}{split}{}",
        cut.file.display(),
        cut.robots,
        if drop.is_empty() { String::new() } else { format!(", landmarks {drop:?} dropped") },
        if reference.is_some() {
            "; truth_<NAME>.g2o is the data set's reference estimate, not measured truth"
        } else {
            ""
        }
    );
    write_split(&chain, cut.robots, &cut.out, &header)
}

/// Cuts `chain` into `robots` robots, writes the scenario and prints what each got.
fn write_split(chain: &Chain, robots: usize, out: &Path, header: &str) -> Result<(), CliError> {
    let split = chain.split(robots, "seg")?;
    say!("{:<8} {:>7} {:>9} {:>10} {:>8}", "robot", "poses", "sightings", "landmarks", "shared");
    for r in &split.robots {
        let mine = r.landmark_ids();
        let shared = split
            .robots
            .iter()
            .filter(|o| o.name != r.name)
            .flat_map(|o| o.landmark_ids())
            .filter(|l| mine.contains(l))
            .collect::<BTreeSet<u64>>()
            .len();
        let sightings = r.measurements.iter().filter(|m| m.landmark().is_some()).count();
        say!("{:<8} {:>7} {:>9} {:>10} {:>8}", r.name, r.poses.len(), sightings, mine.len(), shared);
    }
    say!("(shared: landmarks this robot sees that another robot sees too)");
    split.into_scenario().write(out, header)?;
    say!(
        "wrote {} robots ({} poses, {} landmarks) to {}",
        robots,
        chain.len(),
        chain.landmarks().len(),
        out.display()
    );
    Ok(())
}

fn mrclam(args: MrclamArgs) -> Result<(), CliError> {
    let options = &MrclamOptions {
        odometry_sigma_xy: args.odometry_sigma_xy,
        odometry_sigma_theta: args.odometry_sigma_theta,
        odometry_period: args.odometry_period,
        bearing_sigma: args.bearing_sigma,
        range_sigma_per_metre: args.range_sigma_per_metre,
        range_sigma_min: args.range_sigma_min,
        min_sightings: args.min_sightings,
        max_pose_gap: args.max_pose_gap,
        duration: args.duration,
        truth_swaps: args.swaps.iter().map(|s| (s.0, s.1)).collect(),
        ..Default::default()
    };
    let (dir, out) = (args.dir.as_path(), args.out.as_path());
    let import = import_mrclam(dir, options)?;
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
