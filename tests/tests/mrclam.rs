//! The MRCLAM importer on a committed excerpt of data set 6, and on hand-made folders for the
//! traps and errors.

use slam2d::RobotMeasurement;
use slam2d::import::mrclam::{MrclamOptions, import_mrclam};
use std::path::Path;
use tests::data_dir;

/// Expected counts, computed independently (a short Python script over the excerpt's files):
/// robot, odometry records, measurement records, kept BR lines, robot sightings, unknown
/// barcodes, sparse-landmark sightings dropped, poses, poses with truth, landmarks.
type Counts = (&'static str, usize, usize, usize, usize, usize, usize, usize, usize, usize);

const EXPECTED: [Counts; 5] = [
    ("Robot1", 729, 79, 56, 23, 0, 0, 36, 36, 3),
    ("Robot2", 467, 39, 39, 0, 0, 0, 24, 24, 6),
    ("Robot3", 492, 116, 68, 45, 0, 3, 37, 37, 5),
    ("Robot4", 379, 6, 0, 3, 0, 3, 0, 0, 0),
    ("Robot5", 541, 14, 12, 0, 0, 2, 12, 12, 2),
];

#[test]
fn excerpt_of_set_6_imports_with_exact_counts() {
    let import = import_mrclam(&data_dir("mrclam6_excerpt"), &MrclamOptions::default()).unwrap();
    assert_eq!(import.stats.len(), 5);
    for (s, e) in import.stats.iter().zip(EXPECTED) {
        let got = (
            s.name.as_str(),
            s.odometry_records,
            s.measurement_records,
            s.landmark_measurements,
            s.robot_sightings,
            s.unknown_barcodes,
            s.sparse_landmark_measurements,
            s.poses,
            s.truth_poses,
            s.landmarks,
        );
        assert_eq!(got, e);
        assert_eq!(s.repeated_odometry_times, 0);
    }
    // Robot4 kept nothing: it is left out, with a note.
    let names: Vec<&str> = import.scenario.robots.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(names, ["Robot1", "Robot2", "Robot3", "Robot5"]);
    assert!(import.notes.iter().any(|n| n.contains("Robot4")), "{:?}", import.notes);
    for r in &import.scenario.robots {
        let s = import.stats.iter().find(|s| s.name == r.name).unwrap();
        let odometry =
            r.measurements.iter().filter(|m| matches!(m, RobotMeasurement::Between { .. })).count();
        assert_eq!(odometry, s.poses - 1, "{}: one odometry edge between consecutive poses", r.name);
        assert_eq!(r.measurements.len() - odometry, s.landmark_measurements);
        assert_eq!(r.fix, 1000);
        assert_eq!(import.scenario.truth_poses[&r.name].len(), s.truth_poses);
    }
    assert_eq!(import.scenario.truth_landmarks.as_ref().unwrap().len(), 15);
}

/// The odometry edges, chained, follow the Vicon truth over the 15 s to within what the README
/// measured for dead reckoning (2-3 cm and 0.02-0.06 rad per 5 s window).
#[test]
fn imported_odometry_follows_the_vicon_truth() {
    let import = import_mrclam(&data_dir("mrclam6_excerpt"), &MrclamOptions::default()).unwrap();
    for r in &import.scenario.robots {
        let truth = &import.scenario.truth_poses[&r.name];
        let (first, last) = (truth.first_key_value().unwrap(), truth.last_key_value().unwrap());
        let true_rel = first.1.between(last.1);
        let est_rel = r.poses[first.0].between(&r.poses[last.0]);
        let d = (true_rel.translation() - est_rel.translation()).norm();
        let dth = slam2d::geometry::wrap_angle(true_rel.theta - est_rel.theta).abs();
        assert!(d < 0.15 && dth < 0.15, "{}: {d} m, {dth} rad", r.name);
    }
}

/// Writes a tiny MRCLAM folder: two robots, one landmark barcode per subject.
fn tiny_folder(dir: &Path, odometry1: &str, measurement1: &str) {
    std::fs::create_dir_all(dir).unwrap();
    let header = "# h\n# h\n# h\n# h\n";
    std::fs::write(dir.join("Barcodes.dat"), format!("{header}1 5\n2 14\n6 63\n7 44\n")).unwrap();
    std::fs::write(dir.join("Landmark_Groundtruth.dat"), format!("{header}6 1.0 2.0 0 0\n7 3.0 -1.0 0 0\n"))
        .unwrap();
    std::fs::write(dir.join("Robot1_Odometry.dat"), format!("{header}{odometry1}")).unwrap();
    std::fs::write(dir.join("Robot1_Measurement.dat"), format!("{header}{measurement1}")).unwrap();
    std::fs::write(dir.join("Robot2_Odometry.dat"), format!("{header}0.0 0.1 0.0\n")).unwrap();
    std::fs::write(
        dir.join("Robot2_Measurement.dat"),
        format!("{header}1.0 63 2.0 0.1\n2.0 63 1.9 0.1\n3.0 63 1.8 0.1\n"),
    )
    .unwrap();
}

#[test]
fn traps_are_counted_and_handled() {
    let dir = std::env::temp_dir().join(format!("cfgslam-mrclam-traps-{}", std::process::id()));
    // A repeated odometry time (the later record wins: 0.1 m/s, not 9 m/s), a robot sighting
    // (barcode 14), a misread barcode (52), and a sighting before the first odometry record.
    tiny_folder(
        &dir,
        "1.0 9.0 0.0\n1.0 0.1 0.0\n3.0 0.0 0.0\n",
        "0.5 63 2.0 0.0\n1.5 14 1.0 0.0\n2.0 52 1.0 0.0\n2.0 63 1.9 0.0\n2.5 44 2.0 0.5\n3.0 63 1.8 0.0\n3.0 44 2.0 0.4\n4.0 44 2.1 0.3\n",
    );
    let import = import_mrclam(&dir, &MrclamOptions::default()).unwrap();
    let s = &import.stats[0];
    assert_eq!((s.repeated_odometry_times, s.robot_sightings, s.unknown_barcodes), (1, 1, 1));
    assert_eq!((s.landmark_measurements, s.before_odometry, s.poses, s.landmarks), (6, 1, 5, 2));
    let r = &import.scenario.robots[0];
    // Poses at 0.5, 2.0, 2.5, 3.0, 4.0 s: at rest until 1.0 s, then 0.1 m/s until 3.0 s.
    let xs: Vec<f64> = r.poses.values().map(|p| p.x).collect();
    for (x, want) in xs.iter().zip([0.0, 0.1, 0.15, 0.2, 0.2]) {
        assert!((x - want).abs() < 1e-12, "{xs:?}");
    }
    // No truth for the robots in this folder, but the landmark truth is there.
    assert!(import.scenario.truth_poses.is_empty());
    // Swapping the truth of 6 and 7.
    let swapped =
        import_mrclam(&dir, &MrclamOptions { truth_swaps: vec![(6, 7)], ..Default::default() }).unwrap();
    assert_eq!(swapped.scenario.truth_landmarks.unwrap()[&6], slam2d::Point2::new(3.0, -1.0));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_folders_name_the_file_and_line() {
    let dir = std::env::temp_dir().join(format!("cfgslam-mrclam-bad-{}", std::process::id()));
    let cases: [(&str, &str, &str); 4] = [
        ("1.0 0.1 0.0\n0.5 0.1 0.0\n", "1.0 63 2.0 0.0\n", "Robot1_Odometry.dat:6: time 0.5 goes back"),
        ("1.0 0.1\n", "1.0 63 2.0 0.0\n", "Robot1_Odometry.dat:5: expected 3 columns, found 2"),
        ("1.0 0.1 0.0\n", "1.0 63 x 0.0\n", "Robot1_Measurement.dat:5: \"x\" is not a finite number"),
        ("1.0 0.1 0.0\n", "1.0 63 -2.0 0.0\n", "Robot1_Measurement.dat:5: range -2 must be positive"),
    ];
    for (odo, meas, want) in cases {
        tiny_folder(&dir, odo, meas);
        let e = import_mrclam(&dir, &MrclamOptions::default()).unwrap_err().to_string();
        assert!(e.contains(want), "{e} should contain {want}");
    }
    std::fs::remove_file(dir.join("Barcodes.dat")).unwrap();
    let e = import_mrclam(&dir, &MrclamOptions::default()).unwrap_err().to_string();
    assert!(e.contains("Barcodes.dat: missing"), "{e}");
    let e = import_mrclam(&dir.join("nowhere"), &MrclamOptions::default()).unwrap_err().to_string();
    assert!(e.contains("nowhere"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
    let e = import_mrclam(
        &data_dir("mrclam6_excerpt"),
        &MrclamOptions { truth_swaps: vec![(6, 99)], ..Default::default() },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("truth swap 6,99"), "{e}");
}
