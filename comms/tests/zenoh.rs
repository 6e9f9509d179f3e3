//! Three zenoh sessions in one process, in a chain 0 – 1 – 2 on loopback: node 0's sealed 3 MB
//! payload reaches node 2 through node 1 in frames, although 0 and 2 never connect.
#![cfg(feature = "zenoh")]
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use comms::zenoh::{ZenohConfig, ZenohTransport};
use comms::{Ed25519Seals, Node, NodeId, Payload, ProtocolConfig, SecretKey, Transport, step_node};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Blob(Vec<u8>);
impl Payload for Blob {
    type Delta = ();
}

/// A port free now on 127.0.0.1.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

#[test]
fn a_chain_relays_a_large_sealed_payload() {
    let ports: Vec<u16> = (0..3).map(|_| free_port()).collect();
    let endpoint = |i: usize| format!("tcp/127.0.0.1:{}", ports[i]);
    let key = |i: NodeId| SecretKey::from_seed([i as u8 + 11; 32]);
    let roster: std::collections::BTreeMap<NodeId, _> = (0..3).map(|i| (i, key(i).public())).collect();
    let mut transports = Vec::new();
    let mut nodes = Vec::new();
    for i in 0..3u32 {
        let connect = if i == 0 { vec![] } else { vec![endpoint(i as usize - 1)] };
        let mut config = ZenohConfig::new("chain-test", i, vec![endpoint(i as usize)], connect);
        config.frame_bytes = 256 << 10;
        transports.push(ZenohTransport::open(&config).expect("zenoh session"));
        let seals = Ed25519Seals::new(i, key(i), roster.clone()).unwrap();
        nodes.push(Node::<Blob>::new(i, ProtocolConfig::default()).with_authenticator(Arc::new(seals)));
    }
    let payload: Vec<u8> = (0..3_000_000u32).map(|i| (i % 253) as u8).collect();
    nodes[0].publish(1, Blob(payload.clone()));
    let started = Instant::now();
    let mut tick = 0;
    while nodes[2].slots().version(0).is_none() {
        assert!(started.elapsed() < Duration::from_secs(30), "node 2 never got node 0's payload");
        assert!(!transports[2].neighbours().contains(&0), "0 and 2 are not linked");
        for (n, t) in nodes.iter_mut().zip(&mut transports) {
            step_node(n, t, tick);
        }
        tick += 1;
        std::thread::sleep(Duration::from_millis(20));
    }
    let held = nodes[2].slots().payloads().find(|(o, ..)| *o == 0).map(|(_, _, p)| p.0.clone());
    assert_eq!(held.as_deref(), Some(&payload[..]));
    assert_eq!(transports[1].neighbours(), [0, 2].into());
    let s = transports[2].stats();
    assert!(s.bytes_received > 3_000_000 && s.rejected_frames == 0, "{s:?}");
    assert!(nodes.iter().all(|n| n.stats().rejected() == 0));
    for t in transports {
        t.close();
    }
}
