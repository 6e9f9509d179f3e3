//! Solves the centralized graph cfgslam exports with one of the Rust peers, for
//! `bench/compare_gtsam.py --peers`:
//!
//! ```text
//! cargo run --release --manifest-path bench/peers/Cargo.toml -- factrs|tiny-solver GRAPH [--solution FILE] [--logmap] [--max-iterations N]
//! ```
//!
//! `GRAPH` is what `cfgslam solve DIR --method centralized --export-graph GRAPH` writes. Both
//! peers minimise cfgslam's own residuals (`objective.rs`) from the same start with the same
//! stopping rule (relative decrease 1e-10, absolute 1e-12, at most 100 iterations or N), each with
//! its own differentiation and linear algebra. One line of JSON goes to standard output: the
//! seconds spent reading, building and optimising, the iterations (with what the library calls
//! one), and cfgslam's objective at the start and at the library's solution. `--solution` writes
//! the solution as `VERTEX_SE2`/`VERTEX_XY` lines. `--logmap` measures the pose factors' errors by
//! SE(2)'s logarithm (cfgslam's `--pose-error logmap`, GTSAM's default).

mod graph;
mod objective;
mod with_factrs;
mod with_tiny_solver;

use std::collections::BTreeMap;
use std::io::Write;
use std::process::ExitCode;
use std::time::Instant;

use graph::{Graph, Point, Pose};
use objective::Whitening;

/// When to stop: cfgslam's rule.
pub struct Stopping {
    /// Stop when the cost fell by less than this fraction.
    pub relative: f64,
    /// Stop when the cost (cfgslam's `½ Σ ‖W r‖²`) fell by less than this.
    pub absolute: f64,
    /// At most this many iterations.
    pub max_iterations: usize,
}

/// What one library did.
pub struct Run {
    /// Building its problem from the read graph.
    pub build_seconds: f64,
    /// Its optimiser alone.
    pub optimize_seconds: f64,
    /// Its iterations.
    pub iterations: usize,
    /// What it calls an iteration.
    pub iteration_is: &'static str,
    /// Whether it stopped by a tolerance rather than by the iteration cap.
    pub converged: bool,
    /// The solution.
    pub poses: BTreeMap<u64, Pose>,
    /// The solution.
    pub points: BTreeMap<u64, Point>,
}

fn write_solution(path: &str, run: &Run) -> std::io::Result<()> {
    let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
    for (i, p) in &run.poses {
        writeln!(out, "VERTEX_SE2 {i} {:?} {:?} {:?}", p[0], p[1], p[2].sin().atan2(p[2].cos()))?;
    }
    for (j, p) in &run.points {
        writeln!(out, "VERTEX_XY {j} {:?} {:?}", p[0], p[1])?;
    }
    out.flush()
}

fn run(args: &[String]) -> Result<(), String> {
    let usage =
        "usage: cfgslam-peers factrs|tiny-solver GRAPH [--solution FILE] [--logmap] [--max-iterations N]";
    let logmap = args.iter().any(|a| a == "--logmap");
    let mut args: Vec<&String> = args.iter().filter(|a| *a != "--logmap").collect();
    let mut max_iterations = 100;
    if let Some(i) = args.iter().position(|a| *a == "--max-iterations") {
        let n = args.get(i + 1).ok_or_else(|| format!("--max-iterations needs a count; {usage}"))?;
        max_iterations = n
            .parse()
            .ok()
            .filter(|&n: &usize| n > 0)
            .ok_or_else(|| format!("--max-iterations: `{n}` is not a positive count"))?;
        args.drain(i..i + 2);
    }
    let (library, path, solution) = match args.as_slice() {
        [l, g] => (l.as_str(), g.as_str(), None),
        [l, g, flag, s] if *flag == "--solution" => (l.as_str(), g.as_str(), Some(s.as_str())),
        _ => return Err(usage.to_string()),
    };
    let start = Instant::now();
    let mut graph = Graph::read(path).map_err(|e| e.to_string())?;
    graph.logmap = logmap;
    let white = Whitening::of(&graph).map_err(|e| format!("{path}: {e}"))?;
    let read_seconds = start.elapsed().as_secs_f64();
    let stopping = Stopping { relative: 1e-10, absolute: 1e-12, max_iterations };
    let run = match library {
        "factrs" => with_factrs::solve(&graph, &white, &stopping)?,
        "tiny-solver" => with_tiny_solver::solve(&graph, &white, &stopping)?,
        other => return Err(format!("`{other}` is not a peer; {usage}")),
    };
    let initial_cost = objective::cost(&graph, &white, &graph.poses, &graph.points);
    let final_cost = objective::cost(&graph, &white, &run.poses, &run.points);
    let anchor_drift = graph.fixed.map_or(0.0, |i| {
        let (a, b) = (graph.poses[&i], run.poses[&i]);
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
    });
    if let Some(s) = solution {
        write_solution(s, &run).map_err(|e| format!("{s}: {e}"))?;
    }
    println!(
        "{{\"library\": \"{library}\", \"read_seconds\": {read_seconds}, \"build_seconds\": {}, \"optimize_seconds\": {}, \
         \"iterations\": {}, \"iteration_is\": \"{}\", \"converged\": {}, \"initial_cost\": {initial_cost:?}, \
         \"final_cost\": {final_cost:?}, \"anchor_drift_m\": {anchor_drift:?}}}",
        run.build_seconds, run.optimize_seconds, run.iterations, run.iteration_is, run.converged
    );
    Ok(())
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("cfgslam-peers: {e}");
            ExitCode::FAILURE
        }
    }
}
