//! The scenario format (round trips, every bad-input case) and the centralized solver on the
//! simulated paper scenarios.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use slam2d::format::{
    RobotStream, format_map, format_robot_file, parse_map, parse_robot_file, parse_shared_file,
};
use slam2d::score::aligned_error;
use slam2d::{
    CentralizedOptions, Scenario, ScenarioKind, SimParams, Slam2dError, simulate, solve_centralized,
};
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("slam2d-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn scenarios_and_maps_round_trip_exactly() {
    for kind in [ScenarioKind::Box, ScenarioKind::Tracking] {
        let s = simulate(kind, &SimParams::for_kind(kind), 9).unwrap();
        let dir = tmp(kind.name());
        s.write(&dir, "round trip").unwrap();
        let back = Scenario::load(&dir).unwrap();
        assert_eq!(back, s, "{kind:?}");
    }
    let sol = solve_centralized(
        &simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 2).unwrap(),
        &CentralizedOptions::default(),
    )
    .unwrap();
    let text = format_map(&sol.map, "test");
    let back = parse_map(Path::new("m.g2o"), &text).unwrap();
    assert_eq!(back, sol.map);
}

/// Parses a one-robot file and returns the error message.
fn robot_error(text: &str) -> String {
    match parse_robot_file(Path::new("robot_a.g2o"), "a", text) {
        Ok(_) => panic!("accepted: {text}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn every_bad_robot_line_is_an_error_naming_file_and_line() {
    let head = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\n";
    let cases = [
        ("BOGUS 1 2\n", "robot_a.g2o:3", "unknown tag"),
        ("EDGE_SE2 0 1 1 0 0 100 0 0 100 0\n", "robot_a.g2o:3", "takes 11 fields"),
        ("EDGE_SE2 0 1 1 0 0 100 0 0 100 0 100 7\n", "robot_a.g2o:3", "takes 11 fields"),
        ("EDGE_SE2 0 1 nan 0 0 100 0 0 100 0 100\n", "robot_a.g2o:3", "not finite"),
        ("EDGE_SE2 0 1 inf 0 0 100 0 0 100 0 100\n", "robot_a.g2o:3", "not finite"),
        ("EDGE_SE2 0 1 x 0 0 100 0 0 100 0 100\n", "robot_a.g2o:3", "not a number"),
        ("BR 1 7 0.1 5 0 0.1\n", "robot_a.g2o:3", "sigma must be > 0"),
        ("BR 1 7 0.1 5 0.1 -1\n", "robot_a.g2o:3", "sigma must be > 0"),
        ("BR 1 7 0.1 -5 0.1 0.1\n", "robot_a.g2o:3", "range must be > 0"),
        ("EDGE_SE2 0 1 1 0 0 1 2 0 1 0 1\n", "robot_a.g2o:3", "not positive definite"),
        ("EDGE_SE2_XY 1 7 1 1 -1 0 1\n", "robot_a.g2o:3", "not positive definite"),
        ("EDGE_SE2 0 9 1 0 0 100 0 0 100 0 100\n", "robot_a.g2o:3", "pose 9 has no VERTEX_SE2"),
        ("BR 1 0 0.1 5 0.1 0.1\n", "robot_a.g2o:3", "both a pose and a landmark"),
        ("VERTEX_XY 1 3 4\n", "robot_a.g2o:3", "both a pose and a landmark"),
        ("VERTEX_SE2 1 0 0 0\n", "robot_a.g2o:3", "duplicate VERTEX_SE2"),
        ("VERTEX_XY 5 1 1\nVERTEX_XY 5 1 1\n", "robot_a.g2o:4", "duplicate VERTEX_XY"),
        ("FIX 0\nFIX 1\n", "robot_a.g2o:4", "second FIX"),
        ("FIX 4\n", "robot_a.g2o:3", "pose 4 has no VERTEX_SE2"),
        ("EDGE_SE2 -1 1 1 0 0 100 0 0 100 0 100\n", "robot_a.g2o:3", "non-negative integer"),
        ("# time 9 1.5\n", "robot_a.g2o:3", "time of pose 9, which has no VERTEX_SE2"),
        ("# time 1 1.5\n# time 1 2.5\n", "robot_a.g2o:4", "a second time of pose 1"),
        ("# time 1\n", "robot_a.g2o:3", "time takes 2 fields"),
        ("# time 1 nan\n", "robot_a.g2o:3", "not finite"),
    ];
    for (line, place, what) in cases {
        let msg = robot_error(&format!("{head}{line}"));
        assert!(msg.contains(place) && msg.contains(what), "{line:?} -> {msg}");
    }
    // No poses at all.
    assert!(robot_error("VERTEX_XY 1 0 0\n").contains("no VERTEX_SE2"));
    // Comments and blank lines are fine; FIX defaults to the lowest pose id.
    let ok = parse_robot_file(Path::new("robot_a.g2o"), "a", &format!("# c\n\n{head}VERTEX_SE2 3 0 0 0\n"))
        .unwrap();
    assert_eq!(ok.fix, 0);
    assert!(ok.times.is_empty());
    // Time lines are comments to a plain g2o reader, and round-trip.
    let timed =
        parse_robot_file(Path::new("robot_a.g2o"), "a", &format!("{head}# time 0 0.25\n# time 1 1.5\n"))
            .unwrap();
    assert_eq!(timed.times, [(0, 0.25), (1, 1.5)].into_iter().collect());
    let text = format_robot_file(&timed, "timed");
    assert_eq!(parse_robot_file(Path::new("robot_a.g2o"), "a", &text).unwrap(), timed);
}

#[test]
fn a_robot_stream_reads_a_file_line_by_line_and_refuses_each_bad_line() {
    // Line by line, a robot file (its vertices first, as FORMAT.md writes them) is the file.
    let s = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 3).unwrap();
    for r in &s.robots {
        let text = format_robot_file(r, "stream");
        let mut stream = RobotStream::new(Path::new("<stdin>"), &r.name);
        for line in text.lines() {
            stream.push(line).unwrap();
        }
        assert_eq!(stream.file(), &parse_robot_file(Path::new("f"), &r.name, &text).unwrap());
    }
    // A bad line is refused with its number and leaves the stream as it was.
    let cases = [
        ("EDGE_SE2 0 9 1 0 0 100 0 0 100 0 100", "pose 9 has no VERTEX_SE2 yet"),
        ("BR 1 0 0.1 5 0.1 0.1", "both a pose and a landmark"),
        ("VERTEX_SE2 1 0 0 0", "duplicate VERTEX_SE2"),
        ("BR 1 7 0.1 -5 0.1 0.1", "range must be > 0"),
        ("FIX 4", "pose 4 has no VERTEX_SE2 yet"),
        ("BOGUS", "unknown tag"),
        ("# time 4 1.0", "time of pose 4, which has no VERTEX_SE2 yet"),
        ("# time x 1.0", "non-negative integer"),
    ];
    for (line, what) in cases {
        let mut stream = RobotStream::new(Path::new("<stdin>"), "a");
        for head in ["# a comment", "VERTEX_SE2 0 0 0 0", "VERTEX_SE2 1 1 0 0"] {
            stream.push(head).unwrap();
        }
        let before = stream.file().clone();
        let msg = stream.push(line).unwrap_err().to_string();
        assert!(msg.contains("<stdin>:4") && msg.contains(what), "{line:?} -> {msg}");
        assert_eq!(stream.file(), &before);
        stream.push("EDGE_SE2 0 1 1 0 0 100 0 0 100 0 100").unwrap();
        assert_eq!(stream.file().measurements.len(), 1);
    }
}

#[test]
fn timed_lines_reveal_each_pose_at_its_time_with_the_measurements_it_completes() {
    let text = "VERTEX_SE2 0 0 0 0\n# time 0 0\nVERTEX_SE2 1 1 0 0\n# time 1 2.5\nVERTEX_SE2 2 2 0 0\n# time 2 1\n\
                VERTEX_XY 7 3 3\nEDGE_SE2 0 1 1 0 0 100 0 0 100 0 100\nEDGE_SE2 0 2 2 0 0 100 0 0 100 0 100\n\
                BR 2 7 0.5 3 0.1 0.1\n";
    let r = parse_robot_file(Path::new("robot_a.g2o"), "a", text).unwrap();
    let lines = slam2d::format::timed_lines(&r).unwrap();
    let at = |prefix: &str| lines.iter().find(|(_, l)| l.starts_with(prefix)).map(|(t, _)| *t).unwrap();
    // Pose 2 (at 1 s) comes before pose 1 (at 2.5 s); an edge is known once both its poses are.
    assert_eq!((at("VERTEX_XY 7"), at("VERTEX_SE2 2"), at("VERTEX_SE2 1")), (0.0, 1.0, 2.5));
    assert_eq!((at("EDGE_SE2 0 2"), at("BR 2 7"), at("EDGE_SE2 0 1")), (1.0, 1.0, 2.5));
    assert!(lines.windows(2).all(|w| w[0].0 <= w[1].0));
    let mut stream = RobotStream::new(Path::new("<replay>"), "a");
    for (_, line) in &lines {
        stream.push(line).unwrap();
    }
    let mut back = stream.file().clone();
    assert_eq!(
        (&back.poses, &back.times, &back.landmarks, back.fix),
        (&r.poses, &r.times, &r.landmarks, r.fix)
    );
    back.measurements.sort_by_key(|m| format!("{m:?}"));
    let mut want = r.measurements.clone();
    want.sort_by_key(|m| format!("{m:?}"));
    assert_eq!(back.measurements, want);
    // A pose without a time is named.
    let mut untimed = r.clone();
    untimed.times.remove(&1);
    assert_eq!(slam2d::format::timed_lines(&untimed), Err(1));
}

#[test]
fn bad_shared_lines_and_directories_are_errors() {
    let p = Path::new("shared.g2o");
    assert!(
        parse_shared_file(p, "EDGE_XY_XY 1 1 0 0 1 0 1\n").unwrap_err().to_string().contains("shared.g2o:1")
    );
    assert!(parse_shared_file(p, "VERTEX_SE2 1 0 0 0\n").unwrap_err().to_string().contains("unknown tag"));
    assert!(
        parse_shared_file(p, "EDGE_PRIOR_XY 1 0 0 1 0 0\n")
            .unwrap_err()
            .to_string()
            .contains("not positive definite")
    );
    // An empty directory, a missing one, and a bad robot name.
    let empty = tmp("empty");
    std::fs::create_dir_all(&empty).unwrap();
    assert!(matches!(Scenario::load(&empty), Err(Slam2dError::Scenario { .. })));
    assert!(matches!(Scenario::load(Path::new("/nonexistent/x")), Err(Slam2dError::Io { .. })));
    let bad = tmp("badname");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::write(bad.join("robot_a b.g2o"), "VERTEX_SE2 0 0 0 0\n").unwrap();
    assert!(Scenario::load(&bad).unwrap_err().to_string().contains("must match"));
    // A shared point nothing defines.
    let orphan = tmp("orphan");
    std::fs::create_dir_all(&orphan).unwrap();
    std::fs::write(orphan.join("robot_a.g2o"), "VERTEX_SE2 0 0 0 0\nBR 0 1 0 1 0.1 0.1\n").unwrap();
    std::fs::write(orphan.join("shared.g2o"), "EDGE_PRIOR_XY 77 0 0 1 0 1\n").unwrap();
    assert!(Scenario::load(&orphan).unwrap_err().to_string().contains("point 77"));
    // The same robot file under two names (its information would count twice).
    let twins = tmp("twins");
    std::fs::create_dir_all(&twins).unwrap();
    let text = "VERTEX_SE2 0 0 0 0\nFIX 0\nBR 0 1 0.3 1 0.1 0.1\nBR 0 2 -0.3 1 0.1 0.1\n";
    std::fs::write(twins.join("robot_a.g2o"), text).unwrap();
    std::fs::write(twins.join("robot_b.g2o"), text).unwrap();
    let e = Scenario::load(&twins).unwrap_err().to_string();
    assert!(e.contains("robot_b.g2o") && e.contains("robot_a.g2o") && e.contains("twice"), "{e}");
}

/// On the simulated paper scenarios the centralized solution is at a minimum (gradient norm near
/// zero), its final error is consistent with the noise (twice the error is a chi-square with
/// m − n degrees of freedom: within 5 standard deviations, sqrt(2(m − n))), and the landmark RMSE
/// is of the order of the measurement noise averaged over the sightings.
#[test]
fn centralized_is_at_a_noise_consistent_minimum() {
    for (kind, rmse_bound) in
        [(ScenarioKind::Box, 0.05), (ScenarioKind::Hallway, 0.08), (ScenarioKind::Tracking, 0.2)]
    {
        let s = simulate(kind, &SimParams::for_kind(kind), 7).unwrap();
        let sol = solve_centralized(&s, &CentralizedOptions { polish_step_tol: 1e-10, ..Default::default() })
            .unwrap();
        assert!(sol.report.status.converged());
        let m: usize = s
            .robots
            .iter()
            .flat_map(|r| r.measurements.iter())
            .map(|m| match m {
                slam2d::RobotMeasurement::Between { .. } | slam2d::RobotMeasurement::PosePrior { .. } => 3,
                _ => 2,
            })
            .sum::<usize>()
            + s.shared.as_ref().map_or(0, |sh| 2 * sh.measurements.len());
        let n = sol.report.values.total_dim() - 3;
        let dof = (m - n) as f64;
        let chi2 = 2.0 * sol.report.final_error;
        assert!((chi2 - dof).abs() < 5.0 * (2.0 * dof).sqrt(), "{kind:?}: chi2 {chi2} dof {dof}");
        assert!(sol.gradient_norm < 1e-6, "{kind:?}: gradient {}", sol.gradient_norm);
        let r = aligned_error(&sol.map.landmarks, s.truth_landmarks.as_ref().unwrap()).unwrap();
        eprintln!("{kind:?}: RMSE {:.1} mm, chi2 {chi2:.0} / dof {dof:.0}", r.rmse * 1e3);
        assert!(r.rmse < rmse_bound, "{kind:?}: {}", r.rmse);
    }
}
