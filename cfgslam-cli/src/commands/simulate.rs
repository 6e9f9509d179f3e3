//! `cfgslam simulate`: a scenario directory of the paper's kinds (docs/FORMAT.md).

use super::CliError;
use clap::{Args, ValueEnum};
use slam2d::{ScenarioKind, SimParams, simulate};
use std::path::PathBuf;

/// Arguments of `cfgslam simulate`.
#[derive(Args)]
pub struct SimulateArgs {
    /// Which scenario.
    pub kind: Kind,
    /// Seed of the noise and of the city layout.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output directory (created).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of robots (default: the scenario's).
    #[arg(long)]
    pub robots: Option<usize>,
    /// Steps per robot (default: the scenario's).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Number of landmarks (default: the scenario's).
    #[arg(long)]
    pub landmarks: Option<usize>,
    /// Sensor range in metres.
    #[arg(long)]
    pub range: Option<f64>,
    /// Field of view in degrees.
    #[arg(long)]
    pub fov: Option<f64>,
    /// Odometry translation sigma (m).
    #[arg(long)]
    pub odometry_sigma: Option<f64>,
    /// Odometry heading sigma (rad).
    #[arg(long)]
    pub odometry_theta_sigma: Option<f64>,
    /// Bearing sigma (rad).
    #[arg(long)]
    pub bearing_sigma: Option<f64>,
    /// Range sigma (m).
    #[arg(long)]
    pub range_sigma: Option<f64>,
    /// Inject wrong data associations into the last robot's observations: each landmark it
    /// shares with another robot is picked with this probability and the picked ones swap
    /// labels in pairs; they are listed in wrong_associations.txt.
    #[arg(long, default_value_t = 0.0)]
    pub outliers: f64,
}

/// The scenario kinds.
#[derive(Clone, Copy, ValueEnum)]
pub enum Kind {
    /// Four robots around a box (the paper's Fig. 4).
    Box,
    /// Two robots along a hallway.
    Hallway,
    /// Three stationary robots tracking moving points.
    Tracking,
    /// Robots on a street grid.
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

/// Writes the simulated scenario.
pub fn exec(args: SimulateArgs) -> Result<(), CliError> {
    let kind = ScenarioKind::from(args.kind);
    let d = SimParams::for_kind(kind);
    let p = &SimParams {
        robots: args.robots.unwrap_or(d.robots),
        steps: args.steps.unwrap_or(d.steps),
        landmarks: args.landmarks.unwrap_or(d.landmarks),
        max_range: args.range.unwrap_or(d.max_range),
        fov_degrees: args.fov.unwrap_or(d.fov_degrees),
        odometry_sigma: args.odometry_sigma.unwrap_or(d.odometry_sigma),
        odometry_theta_sigma: args.odometry_theta_sigma.unwrap_or(d.odometry_theta_sigma),
        bearing_sigma: args.bearing_sigma.unwrap_or(d.bearing_sigma),
        range_sigma: args.range_sigma.unwrap_or(d.range_sigma),
        ..d
    };
    let (seed, outliers, out) = (args.seed, args.outliers, args.out.as_path());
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
