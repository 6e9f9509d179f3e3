//! `cfgslam import`: real data sets converted into scenario directories (docs/FORMAT.md).

use super::CliError;
use clap::{Args, Subcommand};
use slam2d::mrclam::{MrclamOptions, TruthSwap, import_mrclam};
use std::path::PathBuf;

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
    }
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
