//! What each fuzz target does with its input (`fuzz/fuzz_targets/`), shared with the stable
//! regression test that replays the committed inputs (`fuzz/corpus`, `fuzz/regressions`): every
//! input must give a value or a typed error, never a panic or a hang.

use cfgslam_cli::team::SlotMap;
use comms::{Ed25519Seals, Node, NodeId, ProtocolConfig, SecretKey};
use std::path::Path;
use std::sync::Arc;

/// The fuzz targets, by name.
pub const TARGETS: [&str; 7] =
    ["robot_file", "map_file", "shared_file", "node_receive", "mrclam", "victoria_park", "dlr"];

/// Runs target `name` on `data`.
///
/// # Panics
/// On an unknown target name (and wherever the code under test panics: that is the finding).
pub fn run(name: &str, data: &[u8]) {
    match name {
        "robot_file" => robot_file(data),
        "map_file" => map_file(data),
        "shared_file" => shared_file(data),
        "node_receive" => node_receive(data),
        "mrclam" => mrclam(data),
        "victoria_park" => victoria_park(data),
        "dlr" => dlr(data),
        other => panic!("no fuzz target {other}"),
    }
}

/// A robot file, parsed whole and line by line.
pub fn robot_file(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    let whole = slam2d::format::parse_robot_file(Path::new("fuzz.g2o"), "r0", &text);
    let mut stream = slam2d::format::RobotStream::new(Path::new("<stdin>"), "r0");
    for line in text.lines() {
        let _ = stream.push(line);
    }
    // A file that parses whole streams to the same file when its vertices come first.
    if let Ok(f) = whole {
        let _ = f.initial_landmarks();
    }
}

/// A map file.
pub fn map_file(data: &[u8]) {
    let _ = slam2d::format::parse_map(Path::new("fuzz.g2o"), &String::from_utf8_lossy(data));
}

/// A shared file.
pub fn shared_file(data: &[u8]) {
    let _ = slam2d::format::parse_shared_file(Path::new("shared.g2o"), &String::from_utf8_lossy(data));
}

/// The first seed's ed25519 keys of a three-robot team.
fn seals(own: NodeId) -> Arc<Ed25519Seals> {
    let key = |i: NodeId| SecretKey::from_seed([i as u8 + 1; 32]);
    let roster = (0..3).map(|i| (i, key(i).public())).collect();
    Arc::new(Ed25519Seals::new(own, key(own), roster).unwrap_or_else(|e| panic!("{e}")))
}

/// Bytes received by a sealed robot node from robot 1: the envelope, the messages, the payloads
/// (contributed maps), deltas against the versions the node holds, and the seal check.
pub fn node_receive(data: &[u8]) {
    let mut node: Node<SlotMap> = Node::new(0, ProtocolConfig::default()).with_authenticator(seals(0));
    node.tick(0, &[1, 2].into());
    let _ = node.receive(1, data);
    let _ = node.receive(2, data);
}

/// An MRCLAM folder whose files are the input cut at `\0` bytes: Barcodes, Landmark_Groundtruth,
/// Robot1_Odometry, Robot1_Measurement, Robot1_Groundtruth.
pub fn mrclam(data: &[u8]) {
    let dir = std::env::temp_dir().join(format!("cfgslam-fuzz-mrclam-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    if std::fs::create_dir_all(&dir).is_err() {
        return;
    }
    let names = [
        "Barcodes.dat",
        "Landmark_Groundtruth.dat",
        "Robot1_Odometry.dat",
        "Robot1_Measurement.dat",
        "Robot1_Groundtruth.dat",
    ];
    for (name, part) in names.iter().zip(data.split(|b| *b == 0)) {
        if std::fs::write(dir.join(name), part).is_err() {
            return;
        }
    }
    let _ = slam2d::import::mrclam::import_mrclam(&dir, &slam2d::import::mrclam::MrclamOptions::default());
}

/// Cuts a chain read from fuzzed input into one to three robots (each cut checked or refused).
fn split_some(chain: &slam2d::import::Chain) {
    for k in 1..=3 {
        if let Ok(split) = chain.split(k, "seg") {
            let _ = split.robots.iter().map(|r| r.initial_landmarks().len()).sum::<usize>();
        }
    }
}

/// A `victoria_park.txt`, read both ways (GTSAM's bearing-range and Cartesian), then cut.
pub fn victoria_park(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    for cartesian in [false, true] {
        let options = slam2d::import::VictoriaParkOptions { cartesian };
        if let Ok(chain) = slam2d::import::parse_victoria_park(Path::new("victoria_park.txt"), &text, options)
        {
            split_some(&chain);
        }
    }
}

/// A DLR `.circles` file and its `truth.txt`, the input cut at the first `\0` byte; the
/// reference attached, then the chain cut.
pub fn dlr(data: &[u8]) {
    let mut parts = data.splitn(2, |b| *b == 0);
    let circles = String::from_utf8_lossy(parts.next().unwrap_or_default());
    let truth = String::from_utf8_lossy(parts.next().unwrap_or_default());
    let options = slam2d::import::DlrOptions::default();
    let Ok(chain) = slam2d::import::parse_dlr(Path::new("map.circles.txt"), &circles, &options) else {
        return;
    };
    let chain = match slam2d::import::parse_dlr_reference(Path::new("truth.txt"), &truth) {
        Ok(reference) => {
            slam2d::import::with_reference(chain.clone(), Path::new("truth.txt"), reference).unwrap_or(chain)
        }
        Err(_) => chain,
    };
    split_some(&chain);
}
