//! Costs of the distributed method as they grow, printed as tables:
//! condensation against trajectory length, merge against robots (and against trajectory length),
//! distributed total against centralized, peak memory, and bytes.
//! Run: `cargo run --release -p tests --example scaling` (several minutes on 2 cores).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use slam2d::distributed::{ContributedMap, LocalOptions, MergeOptions, condense, merge};
use slam2d::{CentralizedOptions, Scenario, ScenarioKind, SimParams, simulate, solve_centralized};
use std::time::Instant;

fn city(robots: usize, steps: usize, landmarks: usize, seed: u64) -> Scenario {
    let p = SimParams { robots, steps, landmarks, ..SimParams::for_kind(ScenarioKind::City) };
    simulate(ScenarioKind::City, &p, seed).expect("simulate")
}

/// Peak resident memory of this process so far (kB), from /proc.
fn peak_kb() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    s.lines().find(|l| l.starts_with("VmHWM:"))?.split_whitespace().nth(1)?.parse().ok()
}

fn merge_options() -> MergeOptions {
    MergeOptions { covariance_limit: 0, ..MergeOptions::default() }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    // Child mode: do one job and report the peak memory.
    if args.len() >= 2 && args[1] == "child" {
        let (robots, steps, landmarks) =
            (args[3].parse().unwrap(), args[4].parse().unwrap(), args[5].parse().unwrap());
        let s = city(robots, steps, landmarks, 1);
        let before = peak_kb().unwrap_or(0);
        match args[2].as_str() {
            "centralized" => {
                solve_centralized(&s, &CentralizedOptions::default()).unwrap();
            }
            _ => {
                condense(&s.robots[0], 1, &LocalOptions::default()).unwrap();
            }
        }
        println!("{} {}", before, peak_kb().unwrap_or(0));
        return;
    }
    faer::set_global_parallelism(faer::Par::Seq);

    println!("Condensation of one robot against trajectory length (100 landmarks in the city):");
    println!(
        "{:>8} {:>10} {:>12} {:>16} {:>10}",
        "poses", "seconds", "LM iters", "s / iteration", "landmarks"
    );
    for steps in [1000usize, 2000, 4000, 8000] {
        let s = city(1, steps, 100, 2);
        let t = Instant::now();
        let c = condense(&s.robots[0], 1, &LocalOptions::default()).unwrap();
        let secs = t.elapsed().as_secs_f64();
        println!(
            "{:>8} {:>10.3} {:>12} {:>16.4} {:>10}",
            steps,
            secs,
            c.iterations,
            secs / c.iterations.max(1) as f64,
            c.map.variables.len()
        );
    }

    println!("\nOne global merge against the number of robots (200 landmarks, 300 and 600 steps each):");
    println!("{:>8} {:>14} {:>14} {:>12}", "robots", "merge s (300)", "merge s (600)", "landmarks");
    for robots in [2usize, 4, 8, 16, 32] {
        let mut row = Vec::new();
        let mut lms = 0;
        for steps in [300usize, 600] {
            let s = city(robots, steps, 200, 3);
            let maps: Vec<ContributedMap> =
                s.robots.iter().map(|r| condense(r, 1, &LocalOptions::default()).unwrap().map).collect();
            let t = Instant::now();
            let m = merge(&maps, None, &merge_options()).unwrap();
            row.push(t.elapsed().as_secs_f64());
            lms = m.map.landmarks.len();
        }
        println!("{:>8} {:>14.3} {:>14.3} {:>12}", robots, row[0], row[1], lms);
    }

    println!("\nDistributed (slowest robot's condensation + one merge) against centralized:");
    println!(
        "{:>12} {:>14} {:>10} {:>14} {:>8} {:>16} {:>14} {:>8}",
        "city", "slowest cond.", "merge", "distributed", "central", "ratio (d / c)", "map bytes", "raw bytes"
    );
    for (robots, steps, landmarks) in [(4usize, 500usize, 200usize), (8, 1000, 500), (16, 1000, 1000)] {
        let s = city(robots, steps, landmarks, 4);
        let mut slowest = 0.0f64;
        let mut maps = Vec::new();
        let mut raw = 0;
        for r in &s.robots {
            let t = Instant::now();
            let c = condense(r, 1, &LocalOptions::default()).unwrap();
            slowest = slowest.max(t.elapsed().as_secs_f64());
            raw += 8 * c.raw_floats;
            maps.push(c.map);
        }
        let t = Instant::now();
        merge(&maps, None, &merge_options()).unwrap();
        let m = t.elapsed().as_secs_f64();
        let t = Instant::now();
        solve_centralized(&s, &CentralizedOptions::default()).unwrap();
        let c = t.elapsed().as_secs_f64();
        let bytes: usize = maps.iter().map(|m| m.size_bytes()).sum();
        println!(
            "{:>12} {:>14.3} {:>10.3} {:>14.3} {:>8.3} {:>16.2} {:>14} {:>8}",
            format!("{robots}x{steps}/{landmarks}"),
            slowest,
            m,
            slowest + m,
            c,
            (slowest + m) / c,
            bytes,
            raw
        );
    }

    println!("\nPeak memory (max RSS, child processes) at 16 robots x 1000 steps, 1000 landmarks:");
    for job in ["centralized", "one-robot"] {
        let out = std::process::Command::new(std::env::current_exe().unwrap())
            .args(["child", job, "16", "1000", "1000"])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        let v: Vec<u64> = text.split_whitespace().filter_map(|x| x.parse().ok()).collect();
        if v.len() == 2 {
            println!(
                "{job:>12}: {:.1} MB (of which {:.1} MB before the solve: the simulated scenario)",
                v[1] as f64 / 1024.0,
                v[0] as f64 / 1024.0
            );
        }
    }
}
