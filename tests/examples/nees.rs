//! Honest uncertainty: the normalised estimation error squared (NEES) `eᵀ Σ⁻¹ e` of every
//! landmark's 2x2 marginal and of every base frame's 3x3 marginal but the anchor's, with `e` the
//! estimate's error against the truth taken in the anchor's true frame (the world seen from the
//! anchor's true `FIX` pose, no fitted alignment, which would bias NEES low; for a base `B`, `e`
//! is `B⁻¹ ∘ B_true` in (x, y, θ), the coordinates of its covariance), over seeds 1..=N of box and of a small city (3 robots x 200 steps, 80 landmarks), for
//! the centralized solution, the paper's method, the defaults, and the defaults with the second
//! robot's data counted twice (a copy under another name, merged through the testing option
//! `MergeOptions::allow_double_counting`; by default such a merge is refused).
//!
//! A consistent estimator gives NEES ~ χ²(2) for landmarks (mean 2, 95% of the values inside
//! the two-sided 95% bounds [0.0506, 7.378]) and χ²(3) for base frames (mean 3, [0.216, 9.348]).
//! The table gives the mean and that fraction over all landmarks (base frames) of all seeds, and
//! the mean after 10, 20, ... seeds.
//!
//! Run: `cargo run --release -p tests --example nees [-- SEEDS] [--svg FILE]` (50 seeds by
//! default; about 3 minutes); `--svg` draws the mean landmark NEES against the number of seeds
//! with the chi-square band (docs/nees.svg).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use nalgebra::{Matrix2, Matrix3, Vector3};
use slam2d::{
    CentralizedOptions, DistributedOptions, GlobalMap, Point2, Scenario, ScenarioKind, SimParams, simulate,
    solve_centralized, solve_distributed,
};
use std::collections::BTreeMap;

/// Two-sided 95% bounds of χ²(2) (`-2 ln(1 - p)` at p = 0.025 and 0.975) and of χ²(3).
const BOUNDS: [(f64, f64); 2] =
    [(0.050635615968579795, 7.377758908227871), (0.2157952826238981, 9.348403604496148)];

const METHODS: [&str; 4] = ["centralized", "paper", "defaults", "defaults, one robot twice"];

/// Every landmark's and every base frame's NEES of `map` against the truth in the anchor's true
/// frame.
fn nees(
    scenario: &Scenario,
    map: &GlobalMap,
    covariances: &BTreeMap<u64, Matrix2<f64>>,
    bases: &BTreeMap<String, Matrix3<f64>>,
) -> [Vec<f64>; 2] {
    let anchor = &scenario.robots[0];
    let true_fix = |r: &slam2d::RobotFile| scenario.truth_poses[&r.name][&r.fix];
    let local_from_world = anchor.poses[&anchor.fix].compose(&true_fix(anchor).inverse());
    let truth = scenario.truth_landmarks.as_ref().unwrap();
    assert_eq!(covariances.len(), map.landmarks.len(), "a landmark without covariance");
    assert_eq!(bases.len() + 1, map.bases.len(), "a base frame without covariance");
    let landmarks = map
        .landmarks
        .iter()
        .map(|(j, p)| {
            let e: Point2 = p - local_from_world.transform_from(&truth[j]);
            (e.transpose() * covariances[j].try_inverse().unwrap() * e)[(0, 0)]
        })
        .collect();
    let frames = bases
        .iter()
        .map(|(name, c)| {
            let r = scenario.robot(name).unwrap();
            let truth = local_from_world.compose(&true_fix(r)).compose(&r.poses[&r.fix].inverse());
            let d = map.bases[name].between(&truth);
            let e = Vector3::new(d.x, d.y, slam2d::geometry::wrap_angle(d.theta));
            (e.transpose() * c.try_inverse().unwrap() * e)[(0, 0)]
        })
        .collect();
    [landmarks, frames]
}

/// The scenario with its second robot's data also under the name `zz_twin` (last by name, so
/// the anchor stays).
fn twice(scenario: &Scenario) -> Scenario {
    let mut s = scenario.clone();
    let mut twin = s.robots[1].clone();
    twin.name = "zz_twin".into();
    s.robots.push(twin);
    s
}

fn main() {
    let seeds: u64 = std::env::args().nth(1).filter(|a| a != "--svg").map_or(50, |a| a.parse().unwrap());
    let city = SimParams { robots: 3, steps: 200, landmarks: 80, ..SimParams::for_kind(ScenarioKind::City) };
    println!(
        "NEES, seeds 1..={seeds}; landmarks chi2(2): mean 2; base frames chi2(3): mean 3; 95% inside the bounds"
    );
    println!(
        "{:<6} {:<26} {:>6} {:>7} {:>7}  {:>6} {:>7} {:>7}  landmark mean after 10, 20, ... seeds",
        "", "method", "lmks", "mean", "inside", "bases", "mean", "inside"
    );
    let svg = std::env::args().skip_while(|a| a != "--svg").nth(1);
    let mut panels = Vec::new();
    for (kind, params) in
        [(ScenarioKind::Box, SimParams::for_kind(ScenarioKind::Box)), (ScenarioKind::City, city)]
    {
        // [method][landmarks, bases]
        let mut values: Vec<[Vec<f64>; 2]> = vec![Default::default(); METHODS.len()];
        let mut running: Vec<Vec<f64>> = vec![Vec::new(); METHODS.len()];
        for seed in 1..=seeds {
            let scenario = simulate(kind, &params, seed).unwrap();
            let with_covariances =
                CentralizedOptions { covariance_limit: 600, ..CentralizedOptions::default() };
            let c = solve_centralized(&scenario, &with_covariances).unwrap();
            let p = solve_distributed(&scenario, &DistributedOptions::paper()).unwrap();
            let d = solve_distributed(&scenario, &DistributedOptions::default()).unwrap();
            let mut options = DistributedOptions::default();
            options.merge.allow_double_counting = true;
            let t = solve_distributed(&twice(&scenario), &options).unwrap();
            let mut twin_bases = t.merged.base_covariances.clone();
            twin_bases.remove("zz_twin");
            let mut twin_map = t.merged.map.clone();
            twin_map.bases.remove("zz_twin");
            let runs = [
                nees(&scenario, &c.map, &c.covariances, &c.base_covariances),
                nees(&scenario, &p.merged.map, &p.merged.covariances, &p.merged.base_covariances),
                nees(&scenario, &d.merged.map, &d.merged.covariances, &d.merged.base_covariances),
                nees(&scenario, &twin_map, &t.merged.covariances, &twin_bases),
            ];
            for ((v, run), r) in values.iter_mut().zip(runs).zip(&mut running) {
                v[0].extend(&run[0]);
                v[1].extend(&run[1]);
                r.push(v[0].iter().sum::<f64>() / v[0].len() as f64);
            }
        }
        for ((m, v), r) in METHODS.iter().zip(&values).zip(&running) {
            let stats = |x: &[f64], (low, high): (f64, f64)| {
                let mean = x.iter().sum::<f64>() / x.len() as f64;
                let inside = x.iter().filter(|v| (low..=high).contains(*v)).count() as f64 / x.len() as f64;
                (mean, inside)
            };
            let (lm, li) = stats(&v[0], BOUNDS[0]);
            let (bm, bi) = stats(&v[1], BOUNDS[1]);
            let r: Vec<String> = r.iter().skip(9).step_by(10).map(|x| format!("{x:.2}")).collect();
            println!(
                "{:<6} {m:<26} {:>6} {lm:>7.3} {li:>7.3}  {:>6} {bm:>7.3} {bi:>7.3}  {}",
                format!("{kind:?}"),
                v[0].len(),
                v[1].len(),
                r.join(" ")
            );
        }
        let per_seed = values[0][0].len() as f64 / seeds as f64;
        panels.push((format!("{kind:?}"), per_seed, running));
    }
    if let Some(path) = svg {
        std::fs::write(&path, plot(&panels)).unwrap();
        println!("wrote {path}");
    }
}

/// The p-quantile of χ²(k), by Wilson and Hilferty's approximation (good to 1e-3 relative from
/// k = 100, the smallest here).
fn chi2_quantile(k: f64, z: f64) -> f64 {
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + z * a.sqrt()).powi(3)
}

/// Mean landmark NEES against the number of seeds, one panel per scenario, with the band a
/// consistent estimator's mean stays in with 95% probability (the mean of M values of χ²(2) is
/// χ²(2M)/M; M grows with the seeds, so the band narrows).
fn plot(panels: &[(String, f64, Vec<Vec<f64>>)]) -> String {
    use std::fmt::Write as _;
    const COLOURS: [&str; 4] = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd"];
    let (w, h, left, top, pw, ph) = (900.0, 380.0, 50.0, 40.0, 390.0, 280.0);
    let (y0, y1) = (1.0, 3.0);
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"Helvetica, Arial, sans-serif\">\n\
         <rect width=\"{w}\" height=\"{h}\" fill=\"#fff\"/>\n\
         <text x=\"12\" y=\"24\" font-size=\"15\" fill=\"#222\">Mean landmark NEES against seeds; grey: 95% band of a consistent estimator (chi-square)</text>\n"
    );
    for (p, (name, per_seed, running)) in panels.iter().enumerate() {
        let ox = left + p as f64 * (pw + 60.0);
        let n = running[0].len();
        let x = |i: usize| ox + pw * i as f64 / (n - 1).max(1) as f64;
        let y = |v: f64| top + ph * (1.0 - (v.clamp(y0, y1) - y0) / (y1 - y0));
        let (mut upper, mut lower) = (Vec::new(), Vec::new());
        for i in 0..n {
            let m = per_seed * (i + 1) as f64;
            upper.push(format!("{:.1},{:.1}", x(i), y(chi2_quantile(2.0 * m, 1.959964) / m)));
            lower.push(format!("{:.1},{:.1}", x(i), y(chi2_quantile(2.0 * m, -1.959964) / m)));
        }
        lower.reverse();
        let _ = writeln!(s, "<polygon points=\"{} {}\" fill=\"#dddddd\"/>", upper.join(" "), lower.join(" "));
        for v in [1.0, 1.5, 2.0, 2.5, 3.0] {
            let _ = writeln!(
                s,
                "<line x1=\"{ox}\" y1=\"{yv:.1}\" x2=\"{:.1}\" y2=\"{yv:.1}\" stroke=\"#{}\"/><text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\" fill=\"#666\">{v}</text>",
                ox + pw,
                if v == 2.0 { "999" } else { "eee" },
                ox - 22.0,
                y(v) + 3.0,
                yv = y(v)
            );
        }
        for i in (0..n).filter(|i| (i + 1) % 10 == 0 || *i == 0) {
            let _ = writeln!(
                s,
                "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\" fill=\"#666\">{}</text>",
                x(i) - 4.0,
                top + ph + 14.0,
                i + 1
            );
        }
        let _ = writeln!(
            s,
            "<text x=\"{ox}\" y=\"{:.1}\" font-size=\"13\" fill=\"#222\">{name}</text>",
            top - 6.0
        );
        for (m, (r, colour)) in running.iter().zip(COLOURS).enumerate() {
            let pts: Vec<String> =
                r.iter().enumerate().map(|(i, v)| format!("{:.1},{:.1}", x(i), y(*v))).collect();
            let _ = writeln!(
                s,
                "<polyline points=\"{}\" fill=\"none\" stroke=\"{colour}\" stroke-width=\"1.5\"/>",
                pts.join(" ")
            );
            if p == 0 {
                let ly = top + ph + 30.0 + 0.0 * m as f64;
                let lx = left + 200.0 * m as f64;
                let _ = writeln!(
                    s,
                    "<line x1=\"{lx}\" y1=\"{ly}\" x2=\"{:.1}\" y2=\"{ly}\" stroke=\"{colour}\" stroke-width=\"2\"/><text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\" fill=\"#222\">{}</text>",
                    lx + 18.0,
                    lx + 22.0,
                    ly + 4.0,
                    METHODS[m]
                );
            }
        }
    }
    s.push_str("</svg>\n");
    s
}
