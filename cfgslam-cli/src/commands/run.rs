//! `cfgslam run`: the asynchronous run of a whole team over a simulated network with faults
//! ([`cfgslam_cli::team`]); writes each robot's final global map and a JSON timeline.

use super::pipeline::PipelineArgs;
use super::{CliError, to_json, write_file};
use cfgslam_cli::team::{AsyncOptions, RobotFailure, Sample, Work, WorkKind, run_scenario};
use clap::Args;
use comms::{NodeId, Stats, Version};
use serde::Serialize;
use slam2d::Scenario;
use slam2d::format::write_map_with_covariances;
use slam2d::score::{AssociationScore, aligned_error};
use slam2d::sim::read_wrong_associations;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `cfgslam run`.
#[derive(Args)]
pub struct RunArgs {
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
    #[arg(long, default_value_t = comms::sim::Faults::default().max_delay)]
    max_delay: u64,
    /// A robot that fails at a mission step, as NAME@STEP (repeatable).
    #[arg(long = "fail", value_name = "NAME@STEP")]
    failures: Vec<RobotFailure>,
    /// Seed of the network faults.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory (created): `map_NAME.g2o` per robot and timeline.json.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    pipeline: PipelineArgs,
}

/// `timeline.json`: how the run ended, and each robot's samples.
#[derive(Serialize)]
struct Timeline<'a> {
    scenario: String,
    converged: bool,
    settle_ticks: u64,
    disagreement_m: f64,
    bytes_sent: u64,
    naive_bytes: u64,
    retried_condensations: usize,
    condense_failures: usize,
    network: NetworkCounts,
    robots: Vec<RobotTimeline<'a>>,
}

/// The simulated network's message counters.
#[derive(Serialize)]
struct NetworkCounts {
    sent: u64,
    delivered: u64,
    lost: u64,
    unreachable: u64,
    duplicated: u64,
}

/// One robot in `timeline.json`.
#[derive(Serialize)]
struct RobotTimeline<'a> {
    name: &'a str,
    alive: bool,
    slots: &'a [(NodeId, Version)],
    final_landmark_rmse: Option<f64>,
    stats: &'a Stats,
    timeline: &'a [Sample],
    /// Each condensation and merge.
    work: &'a [Work],
}

impl RunArgs {
    /// The run's options these arguments choose.
    fn options(&self) -> Result<AsyncOptions, CliError> {
        let options = self.pipeline.options()?;
        let options = AsyncOptions {
            radio_range: self.radio_range,
            faults: comms::sim::Faults {
                loss: self.loss,
                duplicate: self.duplicate,
                min_delay: 1,
                max_delay: self.max_delay,
                seed: self.seed,
            },
            failures: self.failures.iter().map(|f| (f.robot.clone(), f.step)).collect(),
            ..options
        };
        options.validate()?;
        Ok(options)
    }
}

/// Runs the team and writes its maps and timeline.
pub fn exec(args: RunArgs) -> Result<(), CliError> {
    let options = args.options()?;
    let scenario = Scenario::load(&args.dir)?;
    for f in &args.failures {
        scenario.robot(&f.robot)?;
    }
    let (dir, out) = (&args.dir, &args.out);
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
    std::fs::create_dir_all(out).map_err(|e| CliError::Input(format!("{}: {e}", out.display())))?;
    let truth = scenario.truth_landmarks.clone().unwrap_or_default();
    let mut robots = Vec::new();
    for (i, name) in run.robots.iter().enumerate() {
        let (stats, alive) = &run.outcome.nodes[i];
        let rmse =
            run.finals[i].as_ref().and_then(|m| aligned_error(&m.map.landmarks, &truth)).map(|s| s.rmse);
        if let Some(m) = &run.finals[i] {
            write_map_with_covariances(
                &out.join(format!("map_{name}.g2o")),
                &m.map,
                &m.covariances,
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
        robots.push(RobotTimeline {
            name,
            alive: *alive,
            slots: &run.outcome.slots[i],
            final_landmark_rmse: rmse,
            stats,
            timeline: &run.timelines[i],
            work: &run.work[i],
        });
    }
    // With wrong_associations.txt in the scenario: how the first survivor's map scores them.
    let survivor = (0..run.robots.len()).find(|&i| run.outcome.nodes[i].1);
    if let (Some(wrong), Some(m)) =
        (read_wrong_associations(dir)?, survivor.and_then(|i| run.finals[i].as_ref()))
    {
        let s = AssociationScore::of(&wrong, m.rejected.iter().map(|t| (t.robot.as_str(), t.landmark)));
        say!(
            "wrong associations: {} injected, {} released, {} of them right",
            s.injected,
            s.released,
            s.right
        );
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
    // How each robot's work grows with the mission: the last quarter against the first.
    let quarter = (run.steps / 4).max(1);
    let split = |from, to| {
        let (c, m) = (run.work_of(WorkKind::Condensation, from, to), run.work_of(WorkKind::Merge, from, to));
        format!("{:.2} s (condensations {c:.2}, merges {m:.2})", c + m)
    };
    say!(
        "robots' work: {} in the first quarter of the mission, {} in the last, {} after it (feedback)",
        split(0, quarter),
        split(run.steps - quarter, run.steps),
        split(run.steps, u64::MAX)
    );
    if run.retries > 0 {
        say!(
            "{} condensations reached an optimum their previous fit did not admit (a wrong basin) and were \
             solved from the other start too",
            run.retries
        );
    }
    let network = &run.outcome.network;
    let timeline = Timeline {
        scenario: dir.display().to_string(),
        converged: run.outcome.converged,
        settle_ticks: run.outcome.settle_ticks,
        disagreement_m: run.disagreement,
        bytes_sent: run.bytes_sent(),
        naive_bytes: run.naive_bytes,
        retried_condensations: run.retries,
        condense_failures: run.condense_failures,
        network: NetworkCounts {
            sent: network.sent,
            delivered: network.delivered,
            lost: network.lost,
            unreachable: network.unreachable,
            duplicated: network.duplicated,
        },
        robots,
    };
    write_file(&out.join("timeline.json"), &to_json(&timeline)?)?;
    Ok(())
}
