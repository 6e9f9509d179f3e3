//! The binary end to end: demo, simulate → solve → score on each scenario kind, plot, and the
//! error paths (exit 1 with a one-line message).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn cfgslam(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cfgslam")).args(args).output().expect("run cfgslam")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cfgslam-cli-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The JSON file at `path`.
fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn demo_writes_a_valid_svg() {
    let dir = tmp("demo");
    let svg = dir.join("demo.svg");
    let out = cfgslam(&["demo", "--svg", s(&svg)]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("distributed (defaults")
            && stdout.contains("--paper")
            && stdout.contains("centralized")
    );
    // The defaults end at the centralized map: "... e-1N m from the centralized map".
    let line = stdout.lines().find(|l| l.starts_with("distributed (defaults")).unwrap();
    let gap: f64 = line.rsplit("; ").next().unwrap().split(' ').next().unwrap().parse().unwrap();
    assert!(gap < 1e-6, "{line}");
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(text.starts_with("<svg") && text.trim_end().ends_with("</svg>"));
    assert!(text.matches("<ellipse").count() >= 24, "one covariance ellipse per landmark");
}

#[test]
fn simulate_solve_score_round_trip_on_each_kind() {
    for kind in ["box", "hallway", "tracking", "city"] {
        let dir = tmp(kind);
        let scen = dir.join("scenario");
        let mut args = vec!["simulate", kind, "--seed", "3", "--out", s(&scen)];
        if kind == "city" {
            args.extend(["--robots", "3", "--steps", "150", "--landmarks", "60"]);
        }
        let out = cfgslam(&args);
        assert!(out.status.success(), "{kind}: {}", String::from_utf8_lossy(&out.stderr));
        let mut rmse = Vec::new();
        for method in ["distributed", "centralized"] {
            let map = dir.join(format!("{method}.g2o"));
            let report = dir.join(format!("{method}.json"));
            let out =
                cfgslam(&["solve", s(&scen), "--method", method, "--out", s(&map), "--report", s(&report)]);
            assert!(out.status.success(), "{kind} {method}: {}", String::from_utf8_lossy(&out.stderr));
            let json = read_json(&report);
            assert_eq!(json["method"], method);
            assert!(json["iterations"].as_u64().is_some_and(|n| n > 0), "{kind} {method}: {json}");
            for field in ["final_error", "constraint_violation", "solve_seconds", "landmark_rmse"] {
                assert!(
                    json[field].as_f64().is_some_and(f64::is_finite),
                    "{kind} {method}: {field} in {json}"
                );
            }
            assert!(json["raw_measurement_bytes"].as_u64().is_some_and(|n| n > 0));
            let out = cfgslam(&["score", s(&scen), s(&map)]);
            assert!(out.status.success());
            let text = String::from_utf8_lossy(&out.stdout).to_string();
            let value: f64 = text.split_whitespace().nth(2).unwrap().parse().unwrap();
            rmse.push(value);
        }
        // The two methods agree as the distributed-merge tests bound them (RMSE within 1.5x).
        assert!(rmse[0] < 1.5 * rmse[1] + 0.01, "{kind}: {rmse:?}");
        let svg = dir.join("plot.svg");
        let out = cfgslam(&[
            "plot",
            s(&scen),
            s(&dir.join("distributed.g2o")),
            s(&dir.join("centralized.g2o")),
            "--out",
            s(&svg),
        ]);
        assert!(out.status.success());
        assert!(std::fs::read_to_string(&svg).unwrap().contains("</svg>"));
    }
}

fn assert_one_line_error(out: &Output, code: i32, needle: &str) {
    assert_eq!(out.status.code(), Some(code), "stderr: {}", String::from_utf8_lossy(&out.stderr));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    assert!(err.contains(needle), "{err} should mention {needle}");
}

/// `cfgslam run SCENARIO FLAG VALUE --out OUT` fails with a one-line error mentioning `needle`.
fn assert_run_refuses(scenario: &Path, flag: &str, value: &str, out: &Path, needle: &str) {
    assert_one_line_error(&cfgslam(&["run", s(scenario), flag, value, "--out", s(out)]), 1, needle);
}

#[test]
fn error_paths_exit_1_with_one_line() {
    let dir = tmp("errors");
    let out = cfgslam(&["solve", "/nonexistent/dir", "--out", "/tmp/x.g2o"]);
    assert_one_line_error(&out, 1, "/nonexistent/dir");
    // A bad line in a robot file names the file and the line.
    let scen = dir.join("bad");
    std::fs::create_dir_all(&scen).unwrap();
    std::fs::write(
        scen.join("robot_a.g2o"),
        "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 100 0 0 100 0\n",
    )
    .unwrap();
    let out = cfgslam(&["solve", s(&scen), "--out", s(&dir.join("m.g2o"))]);
    assert_one_line_error(&out, 1, "robot_a.g2o:3");
    // An unknown anchor.
    let good = dir.join("good");
    assert!(cfgslam(&["simulate", "box", "--out", s(&good)]).status.success());
    let out = cfgslam(&["solve", s(&good), "--anchor", "nobody", "--out", s(&dir.join("m.g2o"))]);
    assert_one_line_error(&out, 1, "nobody");
    // Conflicting flags: the distributed method's, given to a centralized solve.
    for (flag, value) in [("--backend", "clarabel"), ("--information", "double")] {
        let out = cfgslam(&[
            "solve",
            s(&good),
            "--method",
            "centralized",
            flag,
            value,
            "--out",
            s(&dir.join("m.g2o")),
        ]);
        assert_one_line_error(&out, 1, &format!("{flag} applies to --method distributed only"));
    }
    // An empty directory.
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let out = cfgslam(&["solve", s(&empty), "--out", s(&dir.join("m.g2o"))]);
    assert_one_line_error(&out, 1, "no robot_");
    // Score without truth.
    let out = cfgslam(&["score", s(&scen), s(&dir.join("none.g2o"))]);
    assert_eq!(out.status.code(), Some(1));
    // A replay by the data's times needs every pose's time, and a positive speed.
    let team = dir.join("team");
    let out = cfgslam(&["team", s(&good), "--out", s(&team), "--speed", "10"]);
    assert_one_line_error(&out, 1, "robot_r0.g2o: pose 1000000 has no `# time 1000000 SECONDS` line");
    let out = cfgslam(&["team", s(&good), "--out", s(&team), "--speed", "0"]);
    assert_one_line_error(&out, 1, "--speed 0: data seconds per second must be > 0");
}

#[test]
fn simulate_takes_the_heading_noise_of_odometry() {
    let dir = tmp("heading");
    let scen = dir.join("city");
    let args = ["simulate", "city", "--robots", "1", "--steps", "20", "--out", s(&scen)];
    assert!(cfgslam(&[&args[..], &["--odometry-theta-sigma", "0.002"]].concat()).status.success());
    // The odometry's information on the heading is 1 / σ².
    let robot = std::fs::read_to_string(scen.join("robot_r0.g2o")).unwrap();
    let edge = robot.lines().find(|l| l.starts_with("EDGE_SE2")).unwrap();
    let theta_info: f64 = edge.split_whitespace().last().unwrap().parse().unwrap();
    assert!((theta_info - 1.0 / (0.002f64 * 0.002)).abs() < 1e-6, "{edge}");
    let out = cfgslam(&[&args[..], &["--odometry-theta-sigma=0"]].concat());
    assert_one_line_error(&out, 1, "odometry_theta_sigma must be positive, got 0");
}

#[test]
fn run_writes_maps_and_a_timeline() {
    let dir = tmp("run");
    let scen = dir.join("box");
    assert!(cfgslam(&["simulate", "box", "--out", s(&scen)]).status.success());
    let out_dir = dir.join("out");
    let out = cfgslam(&[
        "run",
        s(&scen),
        "--radio-range",
        "30",
        "--loss",
        "0.3",
        "--fail",
        "r1@40",
        "--out",
        s(&out_dir),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("converged"));
    // Progress without a terminal: a line at every tenth of the mission.
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("step 8/80, ") && stderr.contains("step 80/80, "), "{stderr}");
    let timeline = read_json(&out_dir.join("timeline.json"));
    assert!(timeline["naive_bytes"].as_u64().is_some_and(|n| n > 0), "{timeline}");
    assert_eq!(timeline["retried_condensations"], 0, "no wrong basin on box");
    let robots = timeline["robots"].as_array().unwrap();
    assert_eq!(robots.len(), 4);
    // r1 fails before its first segments leave (the defaults hold two back): only the
    // survivors must have merged.
    let merged = |r: &serde_json::Value| r["timeline"].as_array().is_some_and(|t| !t.is_empty());
    assert!(robots.iter().filter(|r| r["alive"] == true).all(merged));
    assert_eq!(robots[1]["alive"], false, "r1 failed at step 40");
    for r in ["r0", "r2", "r3"] {
        // Each final map carries its landmarks' covariances.
        let path = out_dir.join(format!("map_{r}.g2o"));
        let text = std::fs::read_to_string(&path).unwrap();
        let map = slam2d::format::parse_map(&path, &text).unwrap();
        let covariances = slam2d::format::parse_map_covariances(&path, &text).unwrap();
        assert_eq!(covariances.len(), map.landmarks.len(), "{r}");
    }
    assert_run_refuses(&scen, "--fail", "nobody@3", &out_dir, "nobody");
    assert_run_refuses(&scen, "--fail", "r1", &out_dir, "NAME@STEP");
    assert_run_refuses(&scen, "--loss", "1.5", &out_dir, "loss must be in [0, 1)");
}

#[test]
fn plot_can_solve_and_draw_paths_and_ellipses() {
    let dir = tmp("plot");
    let scen = dir.join("box");
    assert!(cfgslam(&["simulate", "box", "--out", s(&scen)]).status.success());
    let svg = dir.join("p.svg");
    let out = cfgslam(&["plot", s(&scen), "--solve", "distributed", "--out", s(&svg)]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(text.contains("estimated path") && text.matches("<ellipse").count() >= 24);
}

#[test]
fn robust_kernels_from_the_command_line() {
    let dir = tmp("robust");
    let scen = dir.join("box");
    assert!(cfgslam(&["simulate", "box", "--out", s(&scen)]).status.success());
    for method in ["distributed", "centralized"] {
        let out = cfgslam(&[
            "solve",
            s(&scen),
            "--method",
            method,
            "--robust",
            "cauchy",
            "--robust-scale",
            "2",
            "--out",
            s(&dir.join("m.g2o")),
            "--report",
            s(&dir.join("r.json")),
        ]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert_eq!(read_json(&dir.join("r.json"))["robust"], "Cauchy { k: 2.0 }");
    }
    let bad = cfgslam(&[
        "solve",
        s(&scen),
        "--robust",
        "huber",
        "--robust-scale",
        "0",
        "--out",
        s(&dir.join("m.g2o")),
    ]);
    assert_one_line_error(&bad, 1, "--robust-scale");
}

#[test]
fn import_mrclam_excerpt_then_solve() {
    let dir = tmp("mrclam");
    let scen = dir.join("scenario");
    let excerpt = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/data/mrclam6_excerpt");
    let out = cfgslam(&["import", "mrclam", s(&excerpt), "--out", s(&scen)]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("note: Robot4: no landmark measurements kept"), "{stdout}");
    assert!(stdout.contains("wrote 4 robots"), "{stdout}");
    for f in ["robot_Robot1.g2o", "truth_Robot1.g2o", "truth_landmarks.g2o"] {
        assert!(scen.join(f).exists(), "{f}");
    }
    let header = std::fs::read_to_string(scen.join("robot_Robot1.g2o")).unwrap();
    assert!(
        header.starts_with("# cfgslam import mrclam") && header.contains("range sigma max(0.04 r, 0.1 m)")
    );
    // Each pose with its time, from the data set's first odometry record.
    assert!(header.contains("VERTEX_SE2 1000 0 0 0\n# time 1000 "), "{}", &header[..400]);
    let map = dir.join("map.g2o");
    let out =
        cfgslam(&["solve", s(&scen), "--method", "centralized", "--robust", "cauchy", "--out", s(&map)]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report = dir.join("report.json");
    let out = cfgslam(&[
        "solve",
        s(&scen),
        "--robust",
        "gnc",
        "--init",
        "incremental",
        "--window",
        "10",
        "--out",
        s(&map),
        "--report",
        s(&report),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json = read_json(&report);
    assert_eq!(json["robust"], "gnc (Geman-McClure, k = 3)");
    assert_eq!(json["init"], "incremental (window 10)");
    let bad = cfgslam(&["solve", s(&scen), "--init", "incremental", "--window", "0", "--out", s(&map)]);
    assert_eq!(bad.status.code(), Some(1));

    let bad = cfgslam(&["import", "mrclam", s(&excerpt), "--fix-truth-swap", "11", "--out", s(&scen)]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--fix-truth-swap"));
    let bad = cfgslam(&["import", "mrclam", s(&dir), "--out", s(&scen)]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("not a MRCLAM folder"));
}

/// Two standard pose graphs imported and solved centrally: CSAIL has no vertex lines (its start
/// is the composed odometry chain), MIT's loop closures run backwards. With `--pose-error
/// logmap` (GTSAM's objective) each ends at the final cost GTSAM 4.3's Levenberg-Marquardt
/// reaches from the same start (20.275442 and 385.119492, `python3 bench/compare_gtsam.py
/// --pose-graphs`), to the 6 decimals printed; by default (the error pose's coordinates, another
/// objective that differs by terms of third order in the residuals) within 1e-3 of it. The
/// distributed method refuses a graph without landmarks, and a bad line is named.
#[test]
fn import_g2o_pose_graphs_then_solve() {
    let dir = tmp("pose_graphs");
    let data = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/data/pose_graphs");
    for (name, poses, start, gtsam) in [
        ("CSAIL", 1045, "composed along the odometry chain", 20.275442),
        ("MIT", 808, "from its vertices", 385.119492),
    ] {
        let scen = dir.join(name);
        let out = cfgslam(&["import", "g2o", s(&data.join(format!("{name}.g2o"))), "--out", s(&scen)]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            stdout.contains(&format!("robot {name}: {poses} poses")) && stdout.contains(start),
            "{stdout}"
        );
        for (pose_error, tolerance) in [("coordinates", 1e-3 * gtsam), ("logmap", 5e-7)] {
            let report = dir.join(format!("{name}.json"));
            let map = dir.join(format!("{name}-map.g2o"));
            let out = cfgslam(&[
                "solve",
                s(&scen),
                "--method",
                "centralized",
                "--pose-error",
                pose_error,
                "--out",
                s(&map),
                "--report",
                s(&report),
            ]);
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
            let report: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
            assert_eq!(report["pose_error"], pose_error);
            let error = report["final_error"].as_f64().unwrap();
            assert!(
                (error - gtsam).abs() <= tolerance,
                "{name}, {pose_error}: final error {error}, GTSAM's {gtsam}"
            );
        }
        let out = cfgslam(&["solve", s(&scen), "--out", s(&dir.join("d.g2o"))]);
        assert_one_line_error(&out, 1, "no landmarks");
    }
    let bad = dir.join("bad.g2o");
    std::fs::write(&bad, "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0\n").unwrap();
    let out = cfgslam(&["import", "g2o", s(&bad), "--out", s(&dir.join("bad"))]);
    assert_one_line_error(&out, 1, "bad.g2o:3");
}

/// Victoria Park and DLR excerpts cut into robots, solved by the team and centrally: the report
/// gives the centralized objective at the team's solution, --trajectories writes the poses, and
/// bad input is refused with its file and line, or the robot that cannot be placed.
#[test]
fn import_single_vehicle_data_sets_then_solve() {
    let dir = tmp("datasets");
    let data = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/data");
    let vp = data.join("victoria_park_excerpt/victoria_park.txt");
    let scen = dir.join("vp2");
    let out = cfgslam(&["import", "victoria-park", s(&vp), "--robots", "2", "--out", s(&scen)]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("wrote 2 robots (929 poses, 52 landmarks)"), "{stdout}");
    let file = std::fs::read_to_string(scen.join("robot_seg2.g2o")).unwrap();
    assert!(file.contains("GTSAM's load2D") && file.contains("\nBR "), "{file}");
    let (central, team) = (dir.join("central.json"), dir.join("team.json"));
    let out = cfgslam(&[
        "solve",
        s(&scen),
        "--method",
        "centralized",
        "--max-iterations",
        "300",
        "--out",
        s(&dir.join("c.g2o")),
        "--report",
        s(&central),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let poses = dir.join("poses");
    let out = cfgslam(&[
        "solve",
        s(&scen),
        "--out",
        s(&dir.join("d.g2o")),
        "--report",
        s(&team),
        "--trajectories",
        s(&poses),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (c, t) = (
        read_json(&central)["final_error"].as_f64().unwrap(),
        read_json(&team)["centralized_error"].as_f64().unwrap(),
    );
    assert!((t / c - 1.0).abs() < 1e-6, "team {t}, centralized {c}");
    // The team's map carries its covariances; the centralized baseline's does not.
    for (map, lines) in [("d.g2o", 52), ("c.g2o", 0)] {
        let text = std::fs::read_to_string(dir.join(map)).unwrap();
        let covariances = slam2d::format::parse_map_covariances(&dir.join(map), &text).unwrap();
        assert_eq!(covariances.len(), lines, "{map}");
    }
    let seg2 = std::fs::read_to_string(poses.join("trajectory_seg2.g2o")).unwrap();
    assert_eq!(seg2.lines().filter(|l| l.starts_with("VERTEX_SE2 ")).count(), 465);
    let out = cfgslam(&["solve", s(&scen), "--max-iterations", "0", "--out", s(&dir.join("d.g2o"))]);
    assert_one_line_error(&out, 1, "--max-iterations must be at least 1");

    let dlr = data.join("dlr_excerpt/map.circles.txt");
    let scen = dir.join("dlr3");
    let out =
        cfgslam(&["import", "dlr", s(&dlr), "--robots", "3", "--drop-misassociated", "--out", s(&scen)]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("the data set's own estimate, not measured truth"), "{stdout}");
    assert!(scen.join("truth_seg1.g2o").exists());
    let file = std::fs::read_to_string(scen.join("robot_seg1.g2o")).unwrap();
    assert!(file.contains("landmarks {22, 27, 179, 186, 191, 217, 310, 331} dropped"), "{file}");
    // Splitting ids needs the reference to place the sightings, and does not go with dropping.
    let alone = dir.join("alone");
    std::fs::create_dir_all(&alone).unwrap();
    std::fs::copy(&dlr, alone.join("map.circles.txt")).unwrap();
    let out = cfgslam(&[
        "import",
        "dlr",
        s(&alone.join("map.circles.txt")),
        "--split-ids",
        "0.5",
        "--out",
        s(&dir.join("x")),
    ]);
    assert_one_line_error(&out, 1, "--split-ids places the sightings by the reference trajectory");
    let out =
        cfgslam(&["import", "dlr", s(&dlr), "--split-ids", "0.5", "--drop-misassociated", "--out", s(&scen)]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("cannot be used with '--drop-misassociated'"), "{err}");
    let out = cfgslam(&["import", "dlr", s(&dlr), "--split-ids", "0", "--out", s(&dir.join("x"))]);
    assert_one_line_error(&out, 1, "split radius 0 m: must be > 0");

    let bad = dir.join("bad.txt");
    std::fs::write(&bad, "ODOMETRY 0 1 1 0 0 1 0 0 1 0 1\nLANDMARK 1 9 1 1 1 0 2\n").unwrap();
    let out = cfgslam(&["import", "victoria-park", s(&bad), "--out", s(&dir.join("x"))]);
    assert_one_line_error(&out, 1, "bad.txt:2: covariance (1 0 2) is not isotropic");
    let out = cfgslam(&["import", "dlr", s(&dlr), "--robots", "40", "--out", s(&dir.join("x"))]);
    assert_one_line_error(&out, 1, "at least two are needed to place its map: use fewer robots");
}

/// Two shared landmarks that coincide place a robot no better than one: the warning says so.
#[test]
fn a_robot_sharing_coincident_landmarks_is_named() {
    use slam2d::format::RobotMeasurement;
    let dir = tmp("coincident");
    let mut sc = slam2d::simulate(
        slam2d::ScenarioKind::Box,
        &slam2d::SimParams::for_kind(slam2d::ScenarioKind::Box),
        1,
    )
    .unwrap();
    let last = sc.robots.len() - 1;
    let others: std::collections::BTreeSet<u64> =
        sc.robots[..last].iter().flat_map(|r| r.landmark_ids()).collect();
    let a = *sc.robots[last].landmark_ids().intersection(&others).next().unwrap();
    let r = &mut sc.robots[last];
    r.measurements.retain(|m: &RobotMeasurement| m.landmark().is_none_or(|j| !others.contains(&j) || j == a));
    r.landmarks.retain(|j, _| !others.contains(j) || *j == a);
    for r in &mut sc.robots {
        let twins: Vec<RobotMeasurement> = r
            .measurements
            .iter()
            .filter_map(|m| match m {
                RobotMeasurement::BearingRange { i, l, bearing, range, bearing_sigma, range_sigma }
                    if *l == a =>
                {
                    Some(RobotMeasurement::BearingRange {
                        i: *i,
                        l: 9_000,
                        bearing: *bearing,
                        range: *range,
                        bearing_sigma: *bearing_sigma,
                        range_sigma: *range_sigma,
                    })
                }
                _ => None,
            })
            .collect();
        r.measurements.extend(twins);
    }
    sc.write(&dir, "coincident").unwrap();
    for method in ["distributed", "centralized"] {
        let out = cfgslam(&["solve", s(&dir), "--method", method, "--out", s(&dir.join("map.g2o"))]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{err}");
        let want = format!(
            "robot {} is left out of the global map: it shares only landmarks [{a}, 9000], which coincide",
            sc.robots[last].name
        );
        assert!(err.contains(&want), "{method}: {err}");
    }
}

#[test]
fn wrong_associations_are_injected_then_released() {
    let dir = tmp("outliers");
    let scen = dir.join("scenario");
    let out = cfgslam(&["simulate", "box", "--seed", "1", "--outliers", "0.15", "--out", s(&scen)]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("injected 2 wrong associations"));
    let (map, report) = (dir.join("map.g2o"), dir.join("report.json"));
    for extra in [&[][..], &["--keyframes", "auto", "--backend", "substitution"]] {
        let mut args =
            vec!["solve", s(&scen), "--reject-associations", "--out", s(&map), "--report", s(&report)];
        args.extend_from_slice(extra);
        let out = cfgslam(&args);
        assert!(out.status.success(), "{extra:?}: {}", String::from_utf8_lossy(&out.stderr));
        let json = read_json(&report);
        assert_eq!(json["association_precision"], 1.0, "{extra:?}");
        assert_eq!(json["association_recall"], 1.0, "{extra:?}");
        assert_eq!(json["rejected_associations"].as_array().unwrap().len(), 2, "{extra:?}");
    }
    let bad =
        cfgslam(&["solve", s(&scen), "--method", "centralized", "--reject-associations", "--out", s(&map)]);
    assert_eq!(bad.status.code(), Some(1));
}

/// `--information double` keeps the maps' information in 64-bit floats: larger maps, the same
/// map after feedback (a centralized solve refuses the flag: `error_paths_exit_1_with_one_line`).
#[test]
fn information_precision_changes_the_bytes_not_the_map() {
    let dir = tmp("precision");
    let scen = dir.join("scenario");
    assert!(cfgslam(&["simulate", "box", "--seed", "2", "--out", s(&scen)]).status.success());
    let mut solved = Vec::new();
    for precision in ["single", "double"] {
        let (map, report) = (dir.join(format!("{precision}.g2o")), dir.join(format!("{precision}.json")));
        let out = cfgslam(&[
            "solve",
            s(&scen),
            "--information",
            precision,
            "--out",
            s(&map),
            "--report",
            s(&report),
        ]);
        assert!(out.status.success(), "{precision}: {}", String::from_utf8_lossy(&out.stderr));
        let floats = read_json(&report)["contributed_map_floats"].as_u64().unwrap();
        solved.push((slam2d::format::read_map(&map).unwrap(), floats));
    }
    let (max, _, _) = slam2d::score::raw_difference(&solved[0].0.landmarks, &solved[1].0.landmarks);
    assert!(max < 1e-9, "{max:e}");
    assert!(solved[0].1 < solved[1].1, "single {} against double {} words", solved[0].1, solved[1].1);
    assert_run_refuses(&scen, "--information", "half", &dir.join("run"), "half");
}

/// `--threads` sets how many robots condense side by side too: one, two and three threads
/// write the same map file, byte for byte.
#[test]
fn the_thread_count_changes_no_byte_of_the_map() {
    let dir = tmp("threads");
    let scen = dir.join("scenario");
    assert!(cfgslam(&["simulate", "box", "--seed", "3", "--out", s(&scen)]).status.success());
    let maps: Vec<String> = ["1", "2", "3"]
        .iter()
        .map(|threads| {
            let map = dir.join(format!("{threads}.g2o"));
            let out = cfgslam(&["--threads", threads, "solve", s(&scen), "--out", s(&map)]);
            assert!(out.status.success(), "{threads}: {}", String::from_utf8_lossy(&out.stderr));
            std::fs::read_to_string(&map).unwrap()
        })
        .collect();
    assert_eq!(maps[0], maps[1], "one thread against two");
    assert_eq!(maps[0], maps[2], "one thread against three");
}

#[test]
fn keyframes_give_the_same_map_in_sparse_form() {
    let dir = tmp("keyframes");
    let scen = dir.join("scenario");
    let out = cfgslam(&[
        "simulate",
        "city",
        "--robots",
        "2",
        "--steps",
        "300",
        "--landmarks",
        "80",
        "--out",
        s(&scen),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let mut floats = Vec::new();
    for k in ["none", "25", "auto"] {
        let (map, report) = (dir.join(format!("{k}.g2o")), dir.join(format!("{k}.json")));
        let out = cfgslam(&["solve", s(&scen), "--keyframes", k, "--out", s(&map), "--report", s(&report)]);
        assert!(out.status.success(), "{k}: {}", String::from_utf8_lossy(&out.stderr));
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
        floats.push(json["contributed_map_floats"].as_u64().unwrap());
    }
    assert!(floats[2] <= floats[0], "auto is never larger than dense: {floats:?}");
    let bad = cfgslam(&["solve", s(&scen), "--keyframes", "0", "--out", s(&dir.join("x.g2o"))]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("expected none, auto or a positive number"));
    // Feedback works on sparse maps too, and gives the dense feedback map.
    let mut maps = Vec::new();
    for k in ["none", "25"] {
        let map = dir.join(format!("feedback-{k}.g2o"));
        let out = cfgslam(&["solve", s(&scen), "--keyframes", k, "--feedback", "2", "--out", s(&map)]);
        assert!(out.status.success(), "{k}: {}", String::from_utf8_lossy(&out.stderr));
        maps.push(slam2d::format::read_map(&map).unwrap());
    }
    let (max, _, _) = slam2d::score::raw_difference(&maps[0].landmarks, &maps[1].landmarks);
    assert!(max < 1e-6, "{max:e}");
}

#[test]
fn run_takes_the_model_choices_of_solve() {
    let dir = tmp("run-model");
    let scen = dir.join("scenario");
    assert!(cfgslam(&["simulate", "box", "--seed", "3", "--out", s(&scen)]).status.success());
    let out = cfgslam(&[
        "run",
        s(&scen),
        "--robust",
        "cauchy",
        "--keyframes",
        "auto",
        "--reject-associations",
        "--out",
        s(&dir.join("run")),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("survivors' maps identical"));
    assert_run_refuses(
        &scen,
        "--keyframes",
        "x",
        &dir.join("run"),
        "expected none, auto or a positive number",
    );
}

/// `run --feedback N`: the robots' final maps agree with `solve --method centralized`'s to well
/// below a millimetre (the paper's method alone differs by centimetres on box).
#[test]
fn run_with_feedback_ends_at_the_centralized_map() {
    let dir = tmp("run-feedback");
    let scen = dir.join("scenario");
    assert!(cfgslam(&["simulate", "box", "--out", s(&scen)]).status.success());
    let central = dir.join("central.g2o");
    assert!(cfgslam(&["solve", s(&scen), "--method", "centralized", "--out", s(&central)]).status.success());
    let out = cfgslam(&["run", s(&scen), "--feedback", "6", "--out", s(&dir.join("run"))]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let central = slam2d::format::read_map(&central).unwrap();
    for r in ["r0", "r1", "r2", "r3"] {
        let map = slam2d::format::read_map(&dir.join("run").join(format!("map_{r}.g2o"))).unwrap();
        let (max, _, _) = slam2d::score::raw_difference(&map.landmarks, &central.landmarks);
        // The centralized solve stops at LM's usual tolerance, about 1e-5 m from the optimum.
        assert!(max < 1e-4, "{r}: {max:e}");
    }
}

/// `run --keyframes N --relinearise M,R` sends maps as deltas; `--whole-maps` turns them off;
/// `--held-segments 2` sends fewer bytes; a malformed threshold, or held segments without
/// keyframes, is a one-line error. The default warm start ends with the same maps as
/// `--warm-start false` to the optimiser's stop.
#[test]
fn run_sends_deltas_with_relinearisation() {
    let dir = tmp("run-deltas");
    let scen = dir.join("scenario");
    assert!(
        cfgslam(&[
            "simulate",
            "city",
            "--robots",
            "2",
            "--steps",
            "120",
            "--landmarks",
            "50",
            "--out",
            s(&scen)
        ])
        .status
        .success()
    );
    let deltas_with = |relinearise: &str, extra: &[&str]| -> (u64, u64, String) {
        let mut args = vec!["run", s(&scen), "--paper", "--keyframes", "20", "--relinearise", relinearise];
        args.extend_from_slice(extra);
        let out_dir = dir.join(format!("run-{relinearise}-{}", extra.join("_")));
        args.extend_from_slice(&["--out", s(&out_dir)]);
        let out = cfgslam(&args);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let stdout = String::from_utf8_lossy(&out.stdout).to_string();
        let n = stdout
            .split(" maps as deltas")
            .next()
            .and_then(|h| h.rsplit('(').next())
            .unwrap()
            .parse()
            .unwrap();
        let bytes = stdout
            .split(" bytes sent in all")
            .next()
            .and_then(|h| h.rsplit(' ').next())
            .unwrap()
            .parse()
            .unwrap();
        (n, bytes, stdout)
    };
    let deltas = |extra: &[&str]| deltas_with("0.05,0.005", extra);
    let (with, bytes, text) = deltas(&[]);
    assert!(with > 0, "{text}");
    let (without, _, text) = deltas(&["--whole-maps"]);
    assert_eq!(without, 0, "{text}");
    let (_, held, text) = deltas(&["--held-segments", "2"]);
    assert!(held < bytes, "{held} bytes with held segments, {bytes} without: {text}");
    assert_run_refuses(&scen, "--relinearise", "0.05", &dir.join("x"), "expected METRES,RADIANS");
    // Feedback rounds whose segments keep their information send less than those whose
    // segments take it anew.
    let (_, kept, text) = deltas(&["--feedback", "4", "--keep-information", "1,0.03"]);
    let (_, anew, _) = deltas(&["--feedback", "4", "--keep-information", "always"]);
    assert!(kept < anew, "{kept} bytes keeping information, {anew} taking it anew: {text}");
    assert_run_refuses(&scen, "--keep-information", "1", &dir.join("x"), "expected METRES,RADIANS");
    // No thresholds: every factor whose segment keeps its variables and measurements stays.
    let (never, never_bytes, text) = deltas_with("never", &[]);
    assert!(never >= with && never_bytes <= bytes, "{never} deltas, {never_bytes} bytes: {text}");
    let y = dir.join("y");
    let dense = ["run", s(&scen), "--paper", "--held-segments", "1", "--out", s(&y)];
    assert_one_line_error(&cfgslam(&dense), 1, "needs keyframes");
    let map_of = |extra: &[&str], name: &str| {
        let out_dir = dir.join(name);
        let mut args = vec!["run", s(&scen), "--feedback", "0", "--out", s(&out_dir)];
        args.extend_from_slice(extra);
        let out = cfgslam(&args);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        slam2d::format::read_map(&out_dir.join("map_r0.g2o")).unwrap()
    };
    let (cold, warm) = (map_of(&["--warm-start", "false"], "cold"), map_of(&[], "warm"));
    let (max, _, _) = slam2d::score::raw_difference(&warm.landmarks, &cold.landmarks);
    assert!(max < 1e-6, "warm start moved the map by {max:e} m");
}

/// `solve --backend explicit` and `--backend substitution` give the SQP merge's map (sparse maps
/// too), with feedback rounds too (measured on hallway: 2.7e-11 m apart after the default rounds).
#[test]
fn the_substitution_backend_gives_the_same_map() {
    let dir = tmp("substitution");
    let scen = dir.join("scenario");
    assert!(cfgslam(&["simulate", "hallway", "--out", s(&scen)]).status.success());
    let mut maps = Vec::new();
    for backend in ["direct", "explicit", "substitution"] {
        let map = dir.join(format!("{backend}.g2o"));
        let out = cfgslam(&["solve", s(&scen), "--keyframes", "10", "--backend", backend, "--out", s(&map)]);
        assert!(out.status.success(), "{backend}: {}", String::from_utf8_lossy(&out.stderr));
        maps.push(slam2d::format::read_map(&map).unwrap());
    }
    for other in &maps[1..] {
        let (max, _, _) = slam2d::score::raw_difference(&maps[0].landmarks, &other.landmarks);
        // All stop at their default tolerances (SQP 1e-9 stationarity, LM tight): about 1e-6 m.
        assert!(max < 1e-4, "{max:e}");
    }
    // Feedback rounds compose with it: Gauss-Newton steps as the SQP merge's, to the
    // same fixed point (the default rounds, until the map moves by at most 1e-9 m).
    let (direct, substituted) = (dir.join("fd.g2o"), dir.join("fs.g2o"));
    for (backend, map) in [("direct", &direct), ("substitution", &substituted)] {
        let out = cfgslam(&["solve", s(&scen), "--keyframes", "10", "--backend", backend, "--out", s(map)]);
        assert!(out.status.success(), "{backend}: {}", String::from_utf8_lossy(&out.stderr));
    }
    let (a, b) =
        (slam2d::format::read_map(&direct).unwrap(), slam2d::format::read_map(&substituted).unwrap());
    let (max, _, _) = slam2d::score::raw_difference(&a.landmarks, &b.landmarks);
    assert!(max < 1e-8, "feedback by substitution differs from SQP's by {max:e} m");
}

/// A solve whose error is far above its degrees of freedom (here, observations whose sigmas
/// were divided by 5 after simulating) warns on stderr that it may be in a wrong basin, and its
/// report gives the ratio; the simulation as it is passes without a warning.
#[test]
fn an_error_far_above_its_degrees_of_freedom_is_warned_about() {
    let dir = tmp("per_dof");
    let scen = dir.join("box");
    assert!(cfgslam(&["simulate", "box", "--out", s(&scen)]).status.success());
    let solve = |method: &str| {
        let report = dir.join("r.json");
        let out = cfgslam(&[
            "solve",
            s(&scen),
            "--method",
            method,
            "--out",
            s(&dir.join("m.g2o")),
            "--report",
            s(&report),
        ]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        (String::from_utf8_lossy(&out.stderr).into_owned(), std::fs::read_to_string(&report).unwrap())
    };
    let per_dof = |json: &str| -> f64 {
        let report: serde_json::Value = serde_json::from_str(json).unwrap();
        report["error_per_dof"].as_f64().expect("error_per_dof")
    };
    let (stderr, json) = solve("centralized");
    assert!(!stderr.contains("warning"), "{stderr}");
    assert!((0.8..1.2).contains(&per_dof(&json)), "{json}");
    assert!(!solve("distributed").0.contains("warning"));
    for entry in std::fs::read_dir(&scen).unwrap() {
        let path = entry.unwrap().path();
        if !path.file_name().unwrap().to_string_lossy().starts_with("robot_") {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        let tight: Vec<String> = text
            .lines()
            .map(|l| {
                let f: Vec<&str> = l.split_whitespace().collect();
                if f.first() == Some(&"BR") {
                    let sigma = |v: &str| (v.parse::<f64>().unwrap() / 5.0).to_string();
                    format!("{} {} {}", f[..5].join(" "), sigma(f[5]), sigma(f[6]))
                } else {
                    l.to_string()
                }
            })
            .collect();
        std::fs::write(&path, tight.join("\n") + "\n").unwrap();
    }
    let (stderr, json) = solve("centralized");
    assert!(stderr.contains("warning: the centralized solve ended with twice its error"), "{stderr}");
    assert!(stderr.contains("wrong basin") && stderr.contains("--init incremental"), "{stderr}");
    assert!(per_dof(&json) > 3.0, "{json}");
    let (stderr, _) = solve("distributed");
    assert!(stderr.contains("warning: robot r0's local solve ended with twice its error"), "{stderr}");
}

/// Usage errors (clap's) exit 1 with one line, like any bad input; --help and --version exit 0.
#[test]
fn usage_errors_exit_1_with_one_line() {
    assert_one_line_error(&cfgslam(&["solve"]), 1, "required arguments were not provided");
    assert_one_line_error(&cfgslam(&["solve", "/tmp", "--method", "psychic", "--out", "x"]), 1, "psychic");
    assert_one_line_error(&cfgslam(&["solve", "/tmp", "--keyframes", "0", "--out", "x"]), 1, "--keyframes");
    for args in [&["--help"][..], &["--version"], &["solve", "--help"]] {
        let out = cfgslam(args);
        assert_eq!(out.status.code(), Some(0), "{args:?}");
        assert!(!out.stdout.is_empty());
    }
}

/// A solve that cannot reach its goal on valid input exits 2: here the chosen anchor shares no
/// landmark with the other robot (its landmark ids moved by 1000), so it cannot be placed; a
/// robot left out of a distributed merge is named in a warning.
#[test]
fn solver_failures_exit_2() {
    let dir = tmp("unplaced");
    let scen = dir.join("box");
    assert!(cfgslam(&["simulate", "box", "--out", s(&scen)]).status.success());
    let apart = dir.join("apart");
    std::fs::create_dir_all(&apart).unwrap();
    std::fs::copy(scen.join("robot_r0.g2o"), apart.join("robot_r0.g2o")).unwrap();
    let moved: Vec<String> = std::fs::read_to_string(scen.join("robot_r1.g2o"))
        .unwrap()
        .lines()
        .map(|line| {
            let mut f: Vec<String> = line.split_whitespace().map(str::to_string).collect();
            let at = match f.first().map(String::as_str) {
                Some("BR") => 2,
                Some("VERTEX_XY") => 1,
                _ => return line.to_string(),
            };
            f[at] = (f[at].parse::<u64>().unwrap() + 1000).to_string();
            f.join(" ")
        })
        .collect();
    std::fs::write(apart.join("robot_r1.g2o"), moved.join("\n") + "\n").unwrap();
    let out = cfgslam(&[
        "solve",
        s(&apart),
        "--method",
        "centralized",
        "--anchor",
        "r1",
        "--out",
        s(&dir.join("m")),
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", String::from_utf8_lossy(&out.stderr));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.starts_with("solver failed: robot r1 could not be placed"), "{err}");
    // The distributed solve anchored at r0 leaves r1 out, and says so.
    let out = cfgslam(&["solve", s(&apart), "--out", s(&dir.join("d"))]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("left out of the global map") && err.contains("r1"), "{err}");
}

/// A robot sharing one landmark with the others, or none, is left out with a warning that
/// names it and what it shares; the others' map is still made.
#[test]
fn a_robot_sharing_fewer_than_two_landmarks_is_named() {
    use slam2d::format::RobotMeasurement;
    for keep in [0usize, 1] {
        let dir = tmp(&format!("isolated-{keep}"));
        let mut sc = slam2d::simulate(
            slam2d::ScenarioKind::City,
            &slam2d::SimParams {
                robots: 3,
                steps: 120,
                landmarks: 60,
                ..slam2d::SimParams::for_kind(slam2d::ScenarioKind::City)
            },
            3,
        )
        .unwrap();
        let others: std::collections::BTreeSet<u64> =
            sc.robots[..2].iter().flat_map(|r| r.landmark_ids()).collect();
        let r2 = &mut sc.robots[2];
        let shared: Vec<u64> = r2.landmark_ids().intersection(&others).copied().take(keep).collect();
        r2.measurements.retain(|m: &RobotMeasurement| {
            m.landmark().is_none_or(|j| !others.contains(&j) || shared.contains(&j))
        });
        r2.landmarks.retain(|j, _| !others.contains(j) || shared.contains(j));
        sc.write(&dir, "isolated").unwrap();
        let out = cfgslam(&["solve", s(&dir), "--out", s(&dir.join("map.g2o"))]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{err}");
        let what = if keep == 0 { "no landmark".to_string() } else { format!("only landmark {}", shared[0]) };
        assert!(err.contains("robot r2 is left out") && err.contains(&what), "{err}");
    }
}
