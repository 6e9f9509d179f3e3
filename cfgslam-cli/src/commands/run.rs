//! `cfgslam run`: the asynchronous run of a whole team over a simulated network with faults
//! ([`cfgslam_cli::team`]); writes each robot's final global map and a JSON timeline.

use super::{CliError, RobustArgs, to_json, write_file};
use cfgslam_cli::team::{AsyncOptions, RobotFailure, Sample, run_scenario};
use clap::Args;
use comms::{NodeId, Stats, Version};
use serde::Serialize;
use slam2d::Scenario;
use slam2d::distributed::{Keyframes, Relinearise, association_threshold};
use slam2d::format::write_map;
use slam2d::score::aligned_error;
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
    /// Publish a new contributed map every this many steps.
    #[arg(long, default_value_t = AsyncOptions::default().condense_every)]
    condense_every: u64,
    /// Seed of the network faults.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory (created): `map_NAME.g2o` per robot and timeline.json.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    robust: RobustArgs,
    /// The paper's method: dense contributed maps linearised at each robot's optimum, the SQP
    /// merge, no feedback. The flags below change either choice.
    #[arg(long)]
    paper: bool,
    /// Keyframes in the contributed maps: none, N or auto (as for solve; default auto, with
    /// --paper none).
    #[arg(long, value_name = "none|N|auto")]
    keyframes: Option<Keyframes>,
    /// Every robot's merges detect and release wrong inter-robot associations.
    #[arg(long)]
    reject_associations: bool,
    /// After the mission, each robot re-condenses its measurements at its newest global map
    /// and publishes that version, at most this many times and while its map still moves
    /// by more than 1e-9 m (default 10; with --paper, 0). The team converges to the
    /// centralized optimum.
    #[arg(long)]
    feedback: Option<usize>,
    /// Relinearise with thresholds, as METRES,RADIANS (default 0.05,0.0015; with --paper,
    /// always): with keyframes, a robot keeps a segment's factor while the segment keeps its
    /// shape within these (its rigid motion taken out), so a new version repeats most factors
    /// of the last and travels as a delta. `never`: a segment keeps its factor while its
    /// variables and measurements stay the same (fewest bytes; the whole map may turn about the
    /// anchor by a fraction of its uncertainty). `always`: every version linearised anew at the
    /// robot's optimum.
    #[arg(long, value_name = "METRES,RADIANS|never|always", value_parser = parse_relinearise)]
    relinearise: Option<Thresholds>,
    /// With keyframes, hold back the newest N segments of each robot's map: 1 sends a segment
    /// once it is complete, 2 once the robot has moved on past it (fewer versions, fewer bytes,
    /// later news; default 2, with --paper 0). The last version covers everything.
    #[arg(long)]
    held_segments: Option<usize>,
    /// Send every map whole, never as a delta against an older version (the paper's way).
    #[arg(long)]
    whole_maps: bool,
    /// Start each robot's optimiser from its previous version's optimum instead of from dead
    /// reckoning (default true; with --paper, false): long runs condense about twice as fast;
    /// the maps agree with a cold start's to the optimiser's stop (about 1e-7), and feedback
    /// rounds end at the centralized optimum either way.
    #[arg(long, value_name = "true|false")]
    warm_start: Option<bool>,
}

/// The choice of `--relinearise`: thresholds, or none (`always`).
#[derive(Debug, Clone, Copy)]
struct Thresholds(Option<Relinearise>);

/// `--relinearise`: thresholds, `never`, or `always` (no thresholds).
fn parse_relinearise(text: &str) -> Result<Thresholds, slam2d::ParseError> {
    if text.trim() == "always" { Ok(Thresholds(None)) } else { text.parse().map(|r| Thresholds(Some(r))) }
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
    /// Each condensation and merge: (tick, seconds).
    work: &'a [(u64, f64)],
}

impl RunArgs {
    /// The run's options these arguments choose.
    fn options(&self) -> Result<AsyncOptions, CliError> {
        let mut options = AsyncOptions {
            radio_range: self.radio_range,
            faults: comms::sim::Faults {
                loss: self.loss,
                duplicate: self.duplicate,
                min_delay: 1,
                max_delay: self.max_delay,
                seed: self.seed,
            },
            failures: self.failures.iter().map(|f| (f.robot.clone(), f.step)).collect(),
            condense_every: self.condense_every,
            ..if self.paper { AsyncOptions::paper() } else { AsyncOptions::default() }
        };
        options.local.factors = self.robust.factor_options()?;
        if let Some(k) = self.keyframes {
            options.local.partition.keyframes = k;
        }
        if let Some(n) = self.feedback {
            options.feedback_rounds = n;
        }
        if let Some(Thresholds(r)) = self.relinearise {
            options.local.relinearise = r;
        }
        if let Some(n) = self.held_segments {
            options.local.held_segments = n;
        }
        if let Some(w) = self.warm_start {
            options.local.warm_start = w;
        }
        // Held segments need keyframes: a user who asks for dense maps gets none held.
        if options.local.partition.keyframes == Keyframes::None && self.held_segments.is_none() {
            options.local.held_segments = 0;
        }
        if self.whole_maps {
            options.protocol.delta_history = 0;
        }
        if self.reject_associations {
            options.merge.reject_associations = Some(association_threshold(1e-6));
        }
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
    let (first, last): (f64, f64) = (0..run.robots.len())
        .map(|i| (run.work_between(i, 0, quarter), run.work_between(i, run.steps - quarter, run.steps)))
        .fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y));
    let after: f64 = (0..run.robots.len()).map(|i| run.work_between(i, run.steps, u64::MAX)).sum();
    say!(
        "robots' work: {first:.2} s in the first quarter of the mission, {last:.2} s in the last, {after:.2} s after it (feedback)"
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
