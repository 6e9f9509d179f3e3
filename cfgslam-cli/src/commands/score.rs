//! `cfgslam score`: a map's landmark RMSE (and base-frame error) against the scenario's truth.

use super::CliError;
use clap::Args;
use slam2d::Scenario;
use slam2d::format::read_map;
use slam2d::score::{aligned_error, base_frame_error};
use std::path::PathBuf;

/// Arguments of `cfgslam score`.
#[derive(Args)]
pub struct ScoreArgs {
    /// Scenario directory (with truth_landmarks.g2o).
    dir: PathBuf,
    /// The map to score.
    map: PathBuf,
}

/// Scores the map.
pub fn exec(args: ScoreArgs) -> Result<(), CliError> {
    let (dir, map_path) = (args.dir.as_path(), args.map.as_path());
    let scenario = Scenario::load(dir)?;
    let map = read_map(map_path)?;
    let truth = scenario.truth_landmarks.as_ref().ok_or_else(|| {
        CliError::Input(format!("{}: no truth_landmarks.g2o to score against", dir.display()))
    })?;
    let s = aligned_error(&map.landmarks, truth).ok_or_else(|| {
        CliError::Input(format!("{}: fewer than two landmarks in common with the truth", map_path.display()))
    })?;
    say!(
        "landmarks: RMSE {:.6} m, max {:.6} m over {} landmarks (after SE(2) alignment)",
        s.rmse,
        s.max,
        s.count
    );
    // Base frames against the truth of each robot's FIX pose, in their own best alignment.
    if let Some(p) = base_frame_error(&scenario, &map) {
        say!("base frames: RMSE {:.6} m over {} robots (ATE of each robot's fixed pose)", p.rmse, p.count);
    }
    Ok(())
}
