//! The fuzz targets' committed inputs, replayed on stable (CI runs these, not the fuzzers):
//! the seed corpus (`fuzz/corpus/TARGET`) and every input a fuzzer found that once crashed or
//! hung (`fuzz/regressions/TARGET`, each named after what it found). Every one gives a value or
//! a typed error.

use std::path::PathBuf;
use std::time::{Duration, Instant};

fn fuzz_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../fuzz")
}

#[test]
fn every_committed_fuzz_input_gives_a_value_or_an_error() {
    let mut seen = 0;
    for target in tests::fuzzing::TARGETS {
        for kind in ["corpus", "regressions"] {
            let dir = fuzz_dir().join(kind).join(target);
            let Ok(entries) = std::fs::read_dir(&dir) else { continue };
            for e in entries {
                let path = e.unwrap().path();
                let data = std::fs::read(&path).unwrap();
                let started = Instant::now();
                tests::fuzzing::run(target, &data);
                assert!(started.elapsed() < Duration::from_secs(5), "{} is slow", path.display());
                seen += 1;
            }
        }
    }
    assert!(seen >= tests::fuzzing::TARGETS.len(), "only {seen} committed inputs");
}

/// Writes the seed corpus of `node_receive`: an announcement, a sealed transfer of a contributed
/// map, a delta against a version the node holds, and a request
/// (`cargo test --release -p tests -- --ignored write_node_receive_seeds`).
#[test]
#[ignore = "writes fuzz/corpus/node_receive"]
fn write_node_receive_seeds() {
    use cfgslam_cli::team::{SlotMap, revealed};
    use comms::{Ed25519Seals, Message, Node, ProtocolConfig, SecretKey, encode};
    use slam2d::distributed::{LocalOptions, condense};
    use slam2d::{ScenarioKind, SimParams, simulate};
    use std::sync::Arc;
    let key = |i: u32| SecretKey::from_seed([i as u8 + 1; 32]);
    let roster: std::collections::BTreeMap<u32, _> = (0..3).map(|i| (i, key(i).public())).collect();
    let s = simulate(ScenarioKind::Box, &SimParams::for_kind(ScenarioKind::Box), 1).unwrap();
    let map = |t: u64| condense(&revealed(&s.robots[1], 80, t), t + 1, &LocalOptions::default()).unwrap().map;
    let seals = Arc::new(Ed25519Seals::new(1, key(1), roster).unwrap());
    let mut sender: Node<SlotMap> = Node::new(1, ProtocolConfig::default()).with_authenticator(seals);
    let out = fuzz_dir().join("corpus/node_receive");
    std::fs::create_dir_all(&out).unwrap();
    let write = |name: &str, bytes: &[u8]| std::fs::write(out.join(name), bytes).unwrap();
    sender.publish(20, SlotMap { origin: 1, map: map(19), linearised_at: None, complete: false });
    let announce = sender.tick(0, &[0].into());
    write("announce", &announce[0].1);
    let empty =
        encode(&Message::<SlotMap>::Announce { sender: 0, slots: vec![], neighbours: vec![] }).unwrap();
    let (whole, _) = sender.receive(0, &empty);
    write("transfer_whole", &whole[0].1);
    sender.publish(40, SlotMap { origin: 1, map: map(39), linearised_at: None, complete: false });
    let held = encode(&Message::<SlotMap>::Announce { sender: 0, slots: vec![(1, 20)], neighbours: vec![] })
        .unwrap();
    sender.tick(10, &[0].into());
    let (delta, _) = sender.receive(0, &held);
    write("transfer_delta", &delta[0].1);
    write("request", &encode(&Message::<SlotMap>::Request { sender: 1, origins: vec![1, 2] }).unwrap());
}
