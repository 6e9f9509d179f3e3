//! How a robot's zenoh session is set up: its endpoints, failure detection, limits and TLS files.

use crate::{CommsError, NodeId};
use std::path::PathBuf;

/// Mutual TLS: the team's CA and this robot's certificate and key (PEM files).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsFiles {
    /// The team CA's certificate: peers must present a certificate it signed.
    pub ca: PathBuf,
    /// This robot's certificate, signed by the team CA.
    pub certificate: PathBuf,
    /// This robot's private key (PKCS#8).
    pub private_key: PathBuf,
}

/// A robot's zenoh session: peer mode, only the links it is given (multicast and gossip
/// scouting off, so the topology stays what the endpoints say).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ZenohConfig {
    /// The team's name: the first part of every key, so two teams on one network stay apart.
    pub team: String,
    /// This robot's node id.
    pub id: NodeId,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447` (or `tls/…` with [`ZenohConfig::tls`]).
    pub listen: Vec<String>,
    /// Peers' endpoints to connect to (retried until they answer).
    pub connect: Vec<String>,
    /// A link silent for this long is dropped (milliseconds; zenoh's lease).
    pub lease_ms: u64,
    /// Reconnection attempts start after this many milliseconds and back off to `retry_max_ms`.
    pub retry_init_ms: u64,
    /// See `retry_init_ms`.
    pub retry_max_ms: u64,
    /// Largest protocol message, in bytes (larger ones are refused at the sender, counted).
    pub max_message_bytes: usize,
    /// Data bytes per frame: messages are split into frames of at most this size and
    /// reassembled, so zenoh's own size cap never drops one silently.
    pub frame_bytes: usize,
    /// Messages queued per peer; when a peer's queue is full (the peer is frozen or slow), a new
    /// message to it is dropped and counted (the protocol announces again).
    pub queue_messages: usize,
    /// Mutual TLS, or plain TCP when `None`.
    pub tls: Option<TlsFiles>,
}

impl ZenohConfig {
    /// Robot `id` of `team`, listening on `listen`, connecting to `connect`; a 3 s lease,
    /// retries from 0.25 s to 2 s, 64 MiB messages in 1 MiB frames, 32 messages queued per peer,
    /// no TLS.
    pub fn new(team: &str, id: NodeId, listen: Vec<String>, connect: Vec<String>) -> Self {
        ZenohConfig {
            team: team.to_string(),
            id,
            listen,
            connect,
            lease_ms: 3000,
            retry_init_ms: 250,
            retry_max_ms: 2000,
            max_message_bytes: 64 << 20,
            frame_bytes: 1 << 20,
            queue_messages: 32,
            tls: None,
        }
    }

    /// Checks the settings: a valid team name, endpoints of the one protocol the TLS setting
    /// implies, TLS files that exist, sizes that fit.
    ///
    /// # Errors
    /// [`CommsError::Config`] naming the setting.
    pub fn validate(&self) -> Result<(), CommsError> {
        let bad = |m: String| Err(CommsError::Config(m));
        if self.team.is_empty()
            || !self.team.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
        {
            return bad(format!("team name {:?}: use letters, digits, '_' and '-'", self.team));
        }
        let scheme = if self.tls.is_some() { "tls/" } else { "tcp/" };
        for e in self.listen.iter().chain(&self.connect) {
            if !e.starts_with(scheme) {
                let why = if self.tls.is_some() { "with TLS files" } else { "without TLS files" };
                return bad(format!("endpoint {e:?}: {why} endpoints start with {scheme:?}"));
            }
        }
        if let Some(t) = &self.tls {
            for (what, p) in
                [("CA certificate", &t.ca), ("certificate", &t.certificate), ("private key", &t.private_key)]
            {
                if !p.is_file() {
                    return bad(format!("TLS {what} {}: no such file", p.display()));
                }
            }
        }
        if self.frame_bytes == 0 || self.frame_bytes > self.max_message_bytes {
            return bad(format!("frame size {} must be in 1..={}", self.frame_bytes, self.max_message_bytes));
        }
        if self.lease_ms < 100 || self.queue_messages == 0 {
            return bad("the lease is at least 100 ms and queues hold at least one message".into());
        }
        if self.retry_init_ms == 0 || self.retry_max_ms < self.retry_init_ms {
            return bad(format!(
                "retries from {} ms to {} ms: the first is > 0 and the last no smaller",
                self.retry_init_ms, self.retry_max_ms
            ));
        }
        Ok(())
    }

    /// The zenoh configuration.
    pub(crate) fn zenoh(&self) -> Result<::zenoh::Config, CommsError> {
        let list =
            |v: &[String]| format!("[{}]", v.iter().map(|e| format!("{e:?}")).collect::<Vec<_>>().join(","));
        let mut settings: Vec<(&str, String)> = vec![
            ("mode", r#""peer""#.into()),
            ("listen/endpoints", list(&self.listen)),
            ("connect/endpoints", list(&self.connect)),
            ("scouting/multicast/enabled", "false".into()),
            ("scouting/gossip/enabled", "false".into()),
            ("transport/link/tx/lease", self.lease_ms.to_string()),
            (
                "connect/retry",
                format!(
                    "{{period_init_ms:{},period_max_ms:{},period_increase_factor:2}}",
                    self.retry_init_ms, self.retry_max_ms
                ),
            ),
            // Frames are far below it; the cap only bounds what a peer can make us buffer.
            (
                "transport/link/rx/max_message_size",
                (2 * (self.frame_bytes + super::frames::HEADER)).max(1 << 16).to_string(),
            ),
        ];
        if let Some(t) = &self.tls {
            let path = |p: &PathBuf| format!("{:?}", p.display().to_string());
            settings.extend([
                ("transport/link/tls/root_ca_certificate", path(&t.ca)),
                ("transport/link/tls/enable_mtls", "true".into()),
                ("transport/link/tls/listen_certificate", path(&t.certificate)),
                ("transport/link/tls/listen_private_key", path(&t.private_key)),
                ("transport/link/tls/connect_certificate", path(&t.certificate)),
                ("transport/link/tls/connect_private_key", path(&t.private_key)),
            ]);
        }
        let mut c = ::zenoh::Config::default();
        for (key, value) in settings {
            c.insert_json5(key, &value)
                .map_err(|e| CommsError::Config(format!("zenoh setting {key}: {e}")))?;
        }
        Ok(c)
    }
}
