//! A real team: robots as separate `cfgslam robot` processes over zenoh on loopback (ports
//! chosen free at run time), authenticated; each ends with the offline solve's map.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

mod common;

use cfgslam_cli::process::{
    Exit, RobotStatus, TeamFile, TeamMember, make_tls, new_secret_key, write_secret_key,
};
use comms::zenoh::{ZenohConfig, ZenohTransport};
use comms::{
    Ed25519Seals, Message, Node, NodeId, Payload, ProtocolConfig, SecretKey, Transport, decode, encode,
    step_node,
};
use slam2d::format::{GlobalMap, format_robot_measurement, read_map};
use slam2d::score::raw_difference;
use slam2d::{DistributedOptions, Scenario, solve_distributed};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cfgslam-team-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A scenario simulated in `dir` (`cfgslam simulate` with `args`).
fn scenario(dir: &Path, args: &[&str]) -> Scenario {
    common::scenario_from(&[&["simulate"], args].concat(), dir)
}

/// A team file for the scenario's robots on free loopback ports, and their keys in `dir`.
fn team(dir: &Path, scenario: &Scenario) -> PathBuf {
    let robots = scenario
        .robots
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let key = new_secret_key().unwrap();
            write_secret_key(&dir.join(format!("{}.key", r.name)), &key).unwrap();
            TeamMember {
                name: r.name.clone(),
                id: i as NodeId,
                endpoints: vec![format!("tcp/127.0.0.1:{}", free_port())],
                public_key: key.public().to_hex(),
            }
        })
        .collect();
    let path = dir.join("team.toml");
    TeamFile { team: "test".into(), robots }.write(&path).unwrap();
    path
}

/// Starts robot `name` replaying its file (or reading standard input), connecting to `connect`.
fn robot(dir: &Path, name: &str, connect: &[&str], stdin: bool) -> Child {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cfgslam"));
    c.arg("robot").arg("--team").arg(dir.join("team.toml")).args(["--name", name]);
    c.arg("--key").arg(dir.join(format!("{name}.key")));
    if stdin {
        c.arg("--stdin").stdin(Stdio::piped());
    } else {
        c.arg("--input").arg(dir.join("scenario").join(format!("robot_{name}.g2o"))).stdin(Stdio::null());
    }
    c.args(["--rate", "40", "--linger", "2", "--deadline", "100", "--write-every", "0.2", "--out"])
        .arg(dir.join("out"));
    for p in connect {
        c.args(["--connect", p]);
    }
    c.stdout(Stdio::null()).spawn().unwrap()
}

/// Waits for every child (killing the rest after `limit`), asserting each exited 0.
fn wait_all(children: Vec<(String, Child)>, limit: Duration) {
    let started = Instant::now();
    for (name, mut c) in children {
        loop {
            if let Some(s) = c.try_wait().unwrap() {
                assert!(s.success(), "{name} exited with {s}");
                break;
            }
            if started.elapsed() > limit {
                let _ = c.kill();
                panic!("{name} still running after {limit:?}");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

fn status(dir: &Path, name: &str) -> RobotStatus {
    serde_json::from_str(
        &std::fs::read_to_string(dir.join("out").join(format!("status_{name}.json"))).unwrap(),
    )
    .unwrap()
}

fn map(dir: &Path, name: &str) -> GlobalMap {
    read_map(&dir.join("out").join(format!("map_{name}.g2o"))).unwrap()
}

/// Largest landmark difference between a map and the offline solve's (defaults).
fn from_offline(map: &GlobalMap, scenario: &Scenario) -> f64 {
    let offline = solve_distributed(scenario, &DistributedOptions::default()).unwrap().merged.map;
    raw_difference(&map.landmarks, &offline.landmarks).0
}

#[test]
fn a_chain_of_processes_survives_its_relay_restarting_and_ends_at_the_offline_map() {
    let dir = tmp("chain");
    let s = scenario(&dir.join("scenario"), &["city", "--robots", "3", "--steps", "80", "--landmarks", "60"]);
    team(&dir, &s);
    let started = Instant::now();
    let r0 = robot(&dir, "r0", &[], false);
    let r2 = robot(&dir, "r2", &["r1"], false);
    let mut r1 = robot(&dir, "r1", &["r0"], false);
    // Mid-mission (80 steps at 40 a second), the relay dies and comes back.
    std::thread::sleep(Duration::from_millis(1000));
    r1.kill().unwrap();
    r1.wait().unwrap();
    std::thread::sleep(Duration::from_millis(700));
    let r1 = robot(&dir, "r1", &["r0"], false);
    wait_all(vec![("r0".into(), r0), ("r1".into(), r1), ("r2".into(), r2)], Duration::from_secs(120));
    assert!(started.elapsed() < Duration::from_secs(120));
    for name in ["r0", "r1", "r2"] {
        let st = status(&dir, name);
        assert_eq!(st.exit, Some(Exit::Agreed), "{name}");
        assert_eq!(st.rejected, 0, "{name}: {st:?}");
        // The restarted relay's versions are its second epoch's.
        let r1_version = st.slots.iter().find(|(n, _)| n == "r1").map(|(_, v)| *v).unwrap();
        assert_eq!(r1_version >> 32, 1, "{name} holds r1's version {r1_version}");
        let d = from_offline(&map(&dir, name), &s);
        assert!(d < 1e-9, "{name}'s map is {d:.2e} m from the offline solve");
    }
    // r0 and r2 never linked: each heard only r1.
    assert!(!status(&dir, "r0").neighbours.contains(&"r2".to_string()));
}

/// Robot `name`'s file as a driver would write it: each pose's vertex, then the measurements it
/// completes (landmark values and the frame's FIX first).
fn live_lines(s: &Scenario, name: &str) -> Vec<String> {
    let r = s.robot(name).unwrap();
    let mut lines: Vec<String> =
        r.landmarks.iter().map(|(j, p)| format!("VERTEX_XY {j} {} {}", p.x, p.y)).collect();
    let rank: std::collections::BTreeMap<u64, usize> =
        r.poses.keys().enumerate().map(|(k, i)| (*i, k)).collect();
    for (k, (i, p)) in r.poses.iter().enumerate() {
        lines.push(format!("VERTEX_SE2 {i} {} {} {}", p.x, p.y, p.theta));
        if *i == r.fix {
            lines.push(format!("FIX {i}"));
        }
        for m in r.measurements.iter().filter(|m| m.poses().map(|j| rank[&j]).max() == Some(k)) {
            let mut line = String::new();
            format_robot_measurement(&mut line, m, |j| j);
            lines.push(line.trim_end().to_string());
        }
    }
    lines
}

#[test]
fn a_robot_fed_on_standard_input_ends_with_the_map_of_its_replay() {
    let maps: Vec<GlobalMap> = ["replay", "stdin"]
        .iter()
        .map(|how| {
            let dir = tmp(&format!("stdin-{how}"));
            let s = scenario(&dir.join("scenario"), &["hallway", "--seed", "2"]);
            team(&dir, &s);
            let r0 = robot(&dir, "r0", &[], false);
            let mut r1 = robot(&dir, "r1", &["r0"], *how == "stdin");
            if let Some(mut input) = r1.stdin.take() {
                let lines = live_lines(&s, "r1");
                std::thread::spawn(move || {
                    for chunk in lines.chunks(12) {
                        writeln!(input, "{}", chunk.join("\n")).unwrap();
                        std::thread::sleep(Duration::from_millis(25));
                    }
                    // Dropping `input` closes the robot's standard input: its mission ends.
                });
            }
            wait_all(vec![("r0".into(), r0), ("r1".into(), r1)], Duration::from_secs(90));
            let st = status(&dir, "r1");
            assert_eq!((st.exit, st.input_errors, st.rejected), (Some(Exit::Agreed), 0, 0), "{how}");
            let m = map(&dir, "r1");
            assert!(from_offline(&m, &s) < 1e-9, "{how}");
            m
        })
        .collect();
    let d = raw_difference(&maps[0].landmarks, &maps[1].landmarks).0;
    assert!(d < 1e-9, "standard input and replay end {d:.2e} m apart");
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct Note(Vec<u8>);
impl Payload for Note {
    type Delta = ();
}

#[test]
fn outsiders_cannot_connect_and_forged_maps_are_rejected() {
    let dir = tmp("tls");
    let names: Vec<String> = ["r0", "r1", "r2"].map(String::from).to_vec();
    let hosts = ["localhost".to_string(), "127.0.0.1".to_string()];
    let ours = make_tls(&dir.join("team"), "test", &names, &hosts).unwrap();
    let theirs = make_tls(&dir.join("rogue"), "rogue", &["r9".to_string()], &hosts).unwrap();
    let port = free_port();
    let endpoint = format!("tls/127.0.0.1:{port}");
    let open = |id: NodeId, listen: Vec<String>, connect: Vec<String>, tls: comms::zenoh::TlsFiles| {
        let mut c = ZenohConfig::new("test", id, listen, connect);
        c.tls = Some(tls);
        ZenohTransport::open(&c).unwrap()
    };
    let mut t0 = open(0, vec![endpoint.clone()], vec![], ours.robots["r0"].clone());
    let mut t1 = open(
        1,
        vec![format!("tls/127.0.0.1:{}", free_port())],
        vec![endpoint.clone()],
        ours.robots["r1"].clone(),
    );
    let outsider =
        open(9, vec![format!("tls/127.0.0.1:{}", free_port())], vec![endpoint], theirs.robots["r9"].clone());
    let until = |what: &str, f: &dyn Fn() -> bool| {
        let started = Instant::now();
        while !f() {
            assert!(started.elapsed() < Duration::from_secs(10), "{what}");
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    until("r1 never linked to r0", &|| t0.neighbours().contains(&1) && t1.neighbours().contains(&0));
    std::thread::sleep(Duration::from_secs(2));
    assert!(!t0.neighbours().contains(&9) && outsider.neighbours().is_empty(), "an outsider got in");

    // r1, a team member, relays r2's map altered: r0 rejects it, counts it, keeps its slots.
    let key = |i: u8| SecretKey::from_seed([i + 1; 32]);
    let roster: std::collections::BTreeMap<NodeId, _> =
        (0..3).map(|i| (i as NodeId, key(i).public())).collect();
    let sealed = |i: u8| Arc::new(Ed25519Seals::new(i.into(), key(i), roster.clone()).unwrap());
    let mut n0 = Node::<Note>::new(0, ProtocolConfig::default()).with_authenticator(sealed(0));
    let mut n2 = Node::<Note>::new(2, ProtocolConfig::default()).with_authenticator(sealed(2));
    n2.publish(5, Note(b"r2's map".to_vec()));
    let announce = n0.tick(0, &[2].into());
    let (honest, _) = n2.receive(0, &announce[0].1);
    let Message::Transfer { mut maps, .. } = decode::<Note>(&honest[0].1, 2, 1 << 20).unwrap() else {
        panic!()
    };
    maps[0].body = comms::Body::Full(Note(b"a forged map".to_vec()));
    t1.send(0, encode(&Message::Transfer { sender: 1, maps }).unwrap());
    let started = Instant::now();
    while n0.stats().rejected_seal == 0 {
        assert!(started.elapsed() < Duration::from_secs(10), "r0 never got the forgery");
        step_node(&mut n0, &mut t0, 1);
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(n0.stats().rejected_seal, 1);
    assert_eq!(n0.slots().version(2), None, "the forgery changed a slot");
    assert_eq!(n0.take_rejections().len(), 1);
}

#[test]
fn a_signalled_robot_writes_its_map_and_status_and_exits_cleanly() {
    let dir = tmp("signal");
    let s = scenario(&dir.join("scenario"), &["hallway", "--seed", "3"]);
    team(&dir, &s);
    let mut c = Command::new(env!("CARGO_BIN_EXE_cfgslam"));
    c.arg("robot").arg("--team").arg(dir.join("team.toml")).args(["--name", "r0", "--rate", "200"]);
    c.arg("--key").arg(dir.join("r0.key")).arg("--input").arg(dir.join("scenario/robot_r0.g2o"));
    let mut r0 = c.arg("--out").arg(dir.join("out")).stderr(Stdio::null()).spawn().unwrap();
    // Alone, it condenses and merges its own map, then waits for a team that never comes.
    let started = Instant::now();
    while !dir.join("out/map_r0.g2o").exists() {
        assert!(started.elapsed() < Duration::from_secs(30), "no map written");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(500));
    let killed = Command::new("kill").args(["-TERM", &r0.id().to_string()]).status().unwrap();
    assert!(killed.success());
    assert!(r0.wait().unwrap().success());
    let st = status(&dir, "r0");
    assert_eq!((st.exit, st.mission, st.slots.len()), (Some(Exit::Signal), false, 1));
    assert!(!map(&dir, "r0").landmarks.is_empty());
}

#[test]
fn bad_team_files_and_keys_are_one_line_errors() {
    let dir = tmp("errors");
    let s = scenario(&dir.join("scenario"), &["hallway", "--seed", "3"]);
    team(&dir, &s);
    let robot = |team: &Path, key: &Path| {
        let out = Command::new(env!("CARGO_BIN_EXE_cfgslam"))
            .arg("robot")
            .arg("--team")
            .arg(team)
            .args(["--name", "r0", "--key"])
            .arg(key)
            .arg("--input")
            .arg(dir.join("scenario/robot_r0.g2o"))
            .arg("--out")
            .arg(dir.join("out"))
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(1));
        String::from_utf8_lossy(&out.stderr).trim().to_string()
    };
    let wrong = robot(&dir.join("team.toml"), &dir.join("r1.key"));
    assert!(wrong.contains("not the public half"), "{wrong}");
    let text = std::fs::read_to_string(dir.join("team.toml")).unwrap();
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, text.replacen("id = 1", "id = 0", 1)).unwrap();
    let dup = robot(&bad, &dir.join("r0.key"));
    assert!(dup.contains("bad.toml") && dup.contains("share id 0"), "{dup}");
    std::fs::write(&bad, "team = \"x\"\n[[robot]\n").unwrap();
    let syntax = robot(&bad, &dir.join("r0.key"));
    assert!(syntax.contains("bad.toml") && syntax.contains("line 2"), "{syntax}");
    std::fs::write(dir.join("short.key"), "abc\n").unwrap();
    let key = robot(&dir.join("team.toml"), &dir.join("short.key"));
    assert!(key.contains("short.key") && key.contains("64 hex digits"), "{key}");
}

#[test]
fn a_robot_killed_twenty_times_loses_nothing() {
    let dir = tmp("kills");
    let s = scenario(
        &dir.join("scenario"),
        &["city", "--robots", "3", "--steps", "80", "--landmarks", "60", "--seed", "4"],
    );
    team(&dir, &s);
    let r0 = robot(&dir, "r0", &[], false);
    let r2 = robot(&dir, "r2", &["r1"], false);
    let mut r1 = robot(&dir, "r1", &["r0"], false);
    // SIGKILL r1 at pseudo-random moments (60-360 ms apart) through the mission and the
    // feedback rounds; between kills, every map on disk parses and r1's version as r0 holds
    // it never goes back.
    let mut seen = 0;
    let mut x: u64 = 0x2545_f491_4f6c_dd1d;
    for _ in 0..20 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        std::thread::sleep(Duration::from_millis(60 + x % 300));
        r1.kill().unwrap();
        r1.wait().unwrap();
        for name in ["r0", "r1", "r2"] {
            let path = dir.join("out").join(format!("map_{name}.g2o"));
            if path.exists() {
                read_map(&path).unwrap_or_else(|e| panic!("a damaged map file: {e}"));
            }
        }
        if let Ok(text) = std::fs::read_to_string(dir.join("out/status_r0.json")) {
            let st: RobotStatus = serde_json::from_str(&text).unwrap();
            if let Some((_, v)) = st.slots.iter().find(|(n, _)| n == "r1") {
                assert!(*v >= seen, "r0 went from r1's version {seen} to {v}");
                seen = *v;
            }
        }
        r1 = robot(&dir, "r1", &["r0"], false);
    }
    wait_all(vec![("r0".into(), r0), ("r1".into(), r1), ("r2".into(), r2)], Duration::from_secs(120));
    assert_eq!(status(&dir, "r1").epoch, 20);
    for name in ["r0", "r1", "r2"] {
        let st = status(&dir, name);
        assert_eq!((st.exit, st.rejected), (Some(Exit::Agreed), 0), "{name}");
        let d = from_offline(&map(&dir, name), &s);
        assert!(d < 1e-9, "{name}'s map is {d:.2e} m from the offline solve");
    }
}
