//! `cfgslam demo`: the paper's box scenario simulated, solved by the distributed method and
//! centrally, and gossiped by every robot; a table of what each robot ends with and an SVG.

use super::{CliError, write_file};
use crate::figure::{LabeledMap, figure_for};
use cfgslam_cli::team::{AsyncOptions, run_scenario};
use clap::Args;
use slam2d::score::{aligned_error, landmark_rmse};
use slam2d::{
    CentralizedOptions, DistributedOptions, ScenarioKind, SimParams, simulate, solve_centralized,
    solve_distributed,
};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `cfgslam demo`.
#[derive(Args)]
pub struct DemoArgs {
    /// Where to write the picture.
    #[arg(long, default_value = "cfgslam-demo.svg")]
    svg: PathBuf,
    /// Simulation seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// Runs the demo.
pub fn exec(args: DemoArgs) -> Result<(), CliError> {
    let DemoArgs { svg, seed } = args;
    let svg_path = svg.as_path();
    let kind = ScenarioKind::Box;
    let scenario = simulate(kind, &SimParams::for_kind(kind), seed)?;
    say!("cfgslam demo: the paper's box scenario (4 robots x 80 steps, 24 landmarks, seed {seed})\n");
    let t = Instant::now();
    let dist = solve_distributed(&scenario, &super::on_threads(DistributedOptions::default()))?;
    let dist_time = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let paper = solve_distributed(&scenario, &super::on_threads(DistributedOptions::paper()))?;
    let paper_time = t.elapsed().as_secs_f64();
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
    let rp = landmark_rmse(&paper.merged.map, &scenario).unwrap_or(f64::NAN) * 1e3;
    let gap = |m: &slam2d::GlobalMap| slam2d::score::raw_difference(&m.landmarks, &central.map.landmarks).0;
    say!();
    say!(
        "distributed (defaults: sparse maps, merge by substitution, {} feedback rounds): landmark RMSE {rd:.1} mm, \
         {dist_time:.2} s; {:.1e} m from the centralized map",
        dist.history.len() - 1,
        gap(&dist.merged.map)
    );
    say!(
        "distributed (--paper: dense maps, SQP merge, no feedback): landmark RMSE {rp:.1} mm, {} SQP iterations, \
         {paper_time:.2} s; {:.2} mm from the centralized map",
        paper.merged.report.iterations(),
        gap(&paper.merged.map) * 1e3
    );
    say!(
        "centralized (naive approach): landmark RMSE {rc:.1} mm, {} LM iterations, {central_time:.2} s",
        central.report.iterations.len()
    );
    say!(
        "one contributed map per robot: {} bytes in all ({} with --paper); raw measurements: {} bytes ({:.2}x)",
        dist.contributed_bytes(),
        paper.contributed_bytes(),
        dist.raw_bytes(),
        dist.contributed_bytes() as f64 / dist.raw_bytes().max(1) as f64
    );
    let fig = figure_for(
        &scenario,
        &format!("box scenario, seed {seed}: landmark RMSE distributed {rd:.1} mm, centralized {rc:.1} mm"),
        &[
            LabeledMap {
                label: "distributed global map, 95% ellipses".into(),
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
