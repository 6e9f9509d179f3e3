//! Where the bytes of held segments go: one `city` robot's versions as an asynchronous run makes
//! them (a check every 10 steps, automatic keyframes, relinearisation at the default thresholds,
//! `held` segments held back, the last version covering everything, warm starts), each sent as a
//! delta of the one before. Each delta's numbers are split into factors sent for the first time
//! (over variables no earlier version had a factor on), factors sent again (a segment that bent
//! beyond the thresholds since it was last linearised), estimates, and the rest; all as fractions
//! of the robot's raw measurements, with the final map's size beside them. Whatever sends every
//! segment's final factor once costs at least the final map: the target of half the naive bytes
//! leaves the difference for news and for segments sent again.
//!
//! Run: `cargo run --release -p tests --example resends -- ROBOTS STEPS LANDMARKS SEED HELD`
//! (robot 0; default `4 500 200 3 2`, a few seconds; `2 2000 500 1 2` under a minute, `2 8000 2000 1 8`
//! about 7 minutes).
//! `--versions` prints every version too.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use slam2d::delta::{FactorItem, MapDelta};
use slam2d::distributed::{
    Condensation, ContributedMap, Keyframes, LocalOptions, MapFactor, Relinearise, SharedVariable,
    condense_after, coverage,
};
use slam2d::{ScenarioKind, SimParams, simulate};
use std::collections::BTreeSet;

fn variables(map: &ContributedMap, f: &MapFactor) -> Vec<SharedVariable> {
    f.variables.iter().map(|&i| map.variables[i]).collect()
}

fn main() {
    let verbose = std::env::args().any(|a| a == "--versions");
    let numbers: Vec<usize> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .map(|a| a.parse().expect("a number"))
        .collect();
    let [robots, steps, landmarks, seed, held] = numbers[..].try_into().unwrap_or([4, 500, 200, 3, 2]);
    let params = SimParams { robots, steps, landmarks, ..SimParams::for_kind(ScenarioKind::City) };
    let scenario = simulate(ScenarioKind::City, &params, seed as u64).expect("simulate");
    let robot = &scenario.robots[0];
    let mut options = LocalOptions {
        relinearise: Some(Relinearise::default()),
        held_segments: held,
        warm_start: true,
        ..LocalOptions::default()
    };
    options.partition.keyframes = Keyframes::Auto;
    let mut previous: Option<Condensation> = None;
    // Variable sets that have had a factor in some version.
    let mut sent: BTreeSet<Vec<SharedVariable>> = BTreeSet::new();
    let (mut first, mut again, mut estimates, mut total, mut versions) = (0, 0, 0, 0, 0);
    // Poses between the newest one and the last one a version covers, summed over the versions
    // before the last (which covers everything).
    let mut lag = 0;
    let n = robot.poses.len();
    for k in (10..=n).step_by(10).chain((!n.is_multiple_of(10)).then_some(n)) {
        let known = robot.first_poses(k);
        let local = LocalOptions { held_segments: if k == n { 0 } else { held }, ..options.clone() };
        let published = previous.as_ref().map_or(0, |p| p.covered);
        if coverage(&known, &local, previous.as_ref()).expect("coverage") == published {
            continue;
        }
        let c = condense_after(&known, k as u64, &local, previous.as_ref()).expect("condense");
        let delta = previous.as_ref().and_then(|p| MapDelta::between(&c.map, &p.map));
        let (est, size): (usize, usize) = match &delta {
            Some(d) => (d.estimates.iter().map(|(_, e)| 1 + e.len()).sum(), d.floats()),
            None => (c.map.estimates.iter().map(Vec::len).sum(), c.map.floats()),
        };
        let (mut f1, mut f2) = (0, 0);
        let new_factors: Vec<&MapFactor> = match &delta {
            Some(d) => d
                .factors
                .iter()
                .filter_map(|f| if let FactorItem::New(f) = f { Some(f) } else { None })
                .collect(),
            None => c.map.factors.iter().collect(),
        };
        for f in new_factors {
            if sent.insert(variables(&c.map, f)) {
                f1 += f.floats();
            } else {
                f2 += f.floats();
            }
        }
        let ids: Vec<u64> = known.poses.keys().copied().collect();
        let end = c
            .map
            .variables
            .iter()
            .filter_map(|v| if let SharedVariable::Pose(id) = v { ids.binary_search(id).ok() } else { None })
            .max()
            .map_or(0, |i| if c.covered == known.measurements.len() { ids.len() - 1 } else { i });
        if k < n {
            lag += ids.len() - 1 - end;
        }
        if verbose {
            println!(
                "{k:5} poses: covers {:6}, sends {size:7} (first {f1:6}, again {f2:6}, estimates {est:5}), map {:7}",
                c.covered,
                c.map.floats()
            );
        }
        (first, again, estimates, total, versions) =
            (first + f1, again + f2, estimates + est, total + size, versions + 1);
        previous = Some(c);
    }
    let raw = robot.raw_floats() as f64;
    let last = previous.expect("a version");
    println!(
        "city {robots}x{steps}, {landmarks} landmarks, seed {seed}, held {held}, robot 0: {versions} versions \
         (those before the last on average {:.0} poses behind the robot), \
         raw {raw} numbers; of raw: sent {:.3} = factors sent first {:.3} + sent again {:.3} + estimates {:.3} \
         + other {:.3}; final map {:.3} ({} factors)",
        lag as f64 / (versions - 1).max(1) as f64,
        total as f64 / raw,
        first as f64 / raw,
        again as f64 / raw,
        estimates as f64 / raw,
        (total - first - again - estimates) as f64 / raw,
        last.map.floats() as f64 / raw,
        last.map.factors.len()
    );
}
