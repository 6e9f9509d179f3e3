//! The MRCLAM results table: for data sets 6, 7 and 1 (truth of landmarks 11 and 17 swapped back),
//! landmark RMSE after SE(2) alignment and run time of dead reckoning, the centralized solve
//! (plain and Cauchy), and the paper's method (condensed maps merged by SQP) with Cauchy, GNC,
//! and Cauchy after incremental initialisation.
//!
//! ```text
//! cargo run --release -p tests --example mrclam -- DATA   # DATA holds mrclam1, mrclam6, mrclam7; about 5 minutes
//! ```
//!
//! Conversion: `slam2d::import::mrclam::MrclamOptions::default()` (the defaults of `cfgslam import mrclam`).

use slam2d::centralized::{CentralizedOptions, solve_centralized};
use slam2d::distributed::{DistributedOptions, solve_distributed};
use slam2d::graph::FactorOptions;
use slam2d::import::mrclam::{MrclamOptions, import_mrclam};
use slam2d::incremental::{IncrementalOptions, Initialisation};
use slam2d::score::{aligned_error, initialise_base_frames};
use slam2d::{GlobalMap, Scenario};
use std::time::Instant;

fn rmse(landmarks: &std::collections::BTreeMap<u64, slam2d::Point2>, s: &Scenario) -> f64 {
    s.truth_landmarks.as_ref().and_then(|t| aligned_error(landmarks, t)).map_or(f64::NAN, |e| e.rmse)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // The folder that holds mrclam1, mrclam6 and mrclam7 (the UTIAS data sets).
    let Some(data) = std::env::args_os().nth(1).map(std::path::PathBuf::from) else {
        eprintln!(
            "usage: cargo run --release -p tests --example mrclam -- DATA_DIR (holding mrclam1, mrclam6, mrclam7)"
        );
        std::process::exit(1);
    };
    let cauchy = FactorOptions {
        robust: Some(factorgraph::RobustKernel::Cauchy { k: 1.0 }),
        gnc: None,
        ..FactorOptions::default()
    };
    let gnc = FactorOptions { robust: None, gnc: Some(3.0), ..FactorOptions::default() };
    let incremental = Initialisation::Incremental(IncrementalOptions::default());
    println!(
        "{:<6} {:>14} {:>16} {:>16} {:>16} {:>16} {:>22}",
        "set",
        "dead reckoning",
        "central plain",
        "central Cauchy",
        "paper Cauchy",
        "paper GNC",
        "paper Cauchy+incr."
    );
    for (set, swaps) in [("mrclam6", vec![]), ("mrclam7", vec![]), ("mrclam1", vec![(11, 17)])] {
        let import =
            import_mrclam(&data.join(set), &MrclamOptions { truth_swaps: swaps, ..Default::default() })?;
        let s = &import.scenario;
        let local: Vec<_> = s.robots.iter().map(|r| r.initial_landmarks()).collect();
        let dead = rmse(&initialise_base_frames(&local, 0).landmarks, s);
        let mut cells = vec![format!("{:.3} m", dead)];
        let central = |factors: FactorOptions| -> Result<String, slam2d::Slam2dError> {
            let t = Instant::now();
            let c = solve_centralized(s, &CentralizedOptions { factors, ..Default::default() })?;
            Ok(format!("{:.3} m {:>4.1}s", rmse(&c.map.landmarks, s), t.elapsed().as_secs_f64()))
        };
        cells.push(central(FactorOptions::default())?);
        cells.push(central(cauchy)?);
        let distributed =
            |factors: FactorOptions, init: Initialisation| -> Result<String, slam2d::Slam2dError> {
                let mut o = DistributedOptions::paper();
                o.local.factors = factors;
                o.local.init = init;
                let t = Instant::now();
                let d = solve_distributed(s, &o)?;
                let map: &GlobalMap = &d.merged.map;
                Ok(format!("{:.3} m {:>4.1}s", rmse(&map.landmarks, s), t.elapsed().as_secs_f64()))
            };
        cells.push(distributed(cauchy, Initialisation::FromFile)?);
        cells.push(distributed(gnc, Initialisation::FromFile)?);
        cells.push(distributed(cauchy, incremental.clone())?);
        println!(
            "{:<6} {:>14} {:>16} {:>16} {:>16} {:>16} {:>22}",
            set.trim_start_matches("mrclam"),
            cells[0],
            cells[1],
            cells[2],
            cells[3],
            cells[4],
            cells[5]
        );
    }
    Ok(())
}
