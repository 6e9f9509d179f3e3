//! [`ZenohTransport`]: a robot's [`Transport`] over a zenoh peer session.

use super::ZenohConfig;
use super::frames::{Assembled, Reassembly, split};
use super::outbox::Outbox;
use super::stats::{Counters, TransportStats};
use crate::{CommsError, NodeId, Transport};
use ::zenoh::Wait;
use ::zenoh::sample::SampleKind;
use std::collections::BTreeSet;
use std::sync::mpsc::{Receiver, channel};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// A partial message is dropped when its last frame has not come within this time.
const PARTIAL_TIMEOUT: Duration = Duration::from_secs(60);

/// A robot's [`Transport`] over zenoh.
///
/// Keys, under `cfgslam/<team>`: `alive/<id>`, each robot's liveliness token (the robots whose
/// tokens this session sees are its neighbours: with gossip scouting off, only the peers it has
/// a link to); `to/<to>/from/<from>`, the frames of a message from one robot to another (each
/// robot subscribes to `to/<id>/**`). Messages are split into frames of
/// [`ZenohConfig::frame_bytes`] and reassembled; each peer has its own send queue and thread,
/// and frames are put with `Block` congestion control, so nothing is dropped silently and a
/// frozen peer stalls only its own queue.
pub struct ZenohTransport {
    id: NodeId,
    session: ::zenoh::Session,
    outbox: Outbox,
    inbox: Receiver<(NodeId, Vec<u8>)>,
    neighbours: Arc<Mutex<BTreeSet<NodeId>>>,
    reassembly: Reassembly,
    counters: Arc<Counters>,
    stats: TransportStats,
    max_message_bytes: usize,
    frame_bytes: usize,
    next_message: u64,
    _token: ::zenoh::liveliness::LivelinessToken,
    _alive: ::zenoh::pubsub::Subscriber<()>,
    _frames: ::zenoh::pubsub::Subscriber<()>,
}

/// The node id at the end of `key` after `prefix`, as in `<prefix><id>`.
fn id_after(key: &str, prefix: &str) -> Option<NodeId> {
    key.strip_prefix(prefix)?.split('/').next()?.parse().ok()
}

impl ZenohTransport {
    /// Opens the session, declares this robot's liveliness token and starts listening.
    ///
    /// # Errors
    /// [`CommsError::Config`] for invalid settings ([`ZenohConfig::validate`]) or a session zenoh
    /// could not open (e.g. a listening port already in use).
    pub fn open(config: &ZenohConfig) -> Result<Self, CommsError> {
        config.validate()?;
        let session = ::zenoh::open(config.zenoh()?)
            .wait()
            .map_err(|e| CommsError::Config(format!("cannot open the zenoh session: {e}")))?;
        let prefix = format!("cfgslam/{}", config.team);
        let id = config.id;
        let failed =
            |what: &str, e: ::zenoh::Error| CommsError::Config(format!("cannot declare {what}: {e}"));

        let neighbours = Arc::new(Mutex::new(BTreeSet::new()));
        let alive_prefix = format!("{prefix}/alive/");
        let seen = neighbours.clone();
        let alive = session
            .liveliness()
            .declare_subscriber(format!("{prefix}/alive/*"))
            .history(true)
            .callback(move |sample| {
                let Some(peer) = id_after(sample.key_expr().as_str(), &alive_prefix) else { return };
                if peer == id {
                    return;
                }
                let mut n = seen.lock().unwrap_or_else(PoisonError::into_inner);
                match sample.kind() {
                    SampleKind::Put => n.insert(peer),
                    SampleKind::Delete => n.remove(&peer),
                };
            })
            .wait()
            .map_err(|e| failed("the liveliness subscriber", e))?;

        let counters = Arc::new(Counters::default());
        let (tx, inbox) = channel();
        let from_prefix = format!("{prefix}/to/{id}/from/");
        let received = counters.clone();
        let frames = session
            .declare_subscriber(format!("{prefix}/to/{id}/from/*"))
            .callback(move |sample| {
                let Some(from) = id_after(sample.key_expr().as_str(), &from_prefix) else { return };
                let bytes = sample.payload().to_bytes().into_owned();
                received.received(bytes.len() as u64);
                // The receiver lives as long as the transport; a send after that is moot.
                let _ = tx.send((from, bytes));
            })
            .wait()
            .map_err(|e| failed("the message subscriber", e))?;
        let token = session
            .liveliness()
            .declare_token(format!("{prefix}/alive/{id}"))
            .wait()
            .map_err(|e| failed("the liveliness token", e))?;
        let outbox = Outbox::new(session.clone(), prefix, id, config.queue_messages, counters.clone());
        // Message numbers start from the clock so a restarted robot's frames never join the
        // partial messages of its previous run.
        let next_message = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        Ok(ZenohTransport {
            id,
            session,
            outbox,
            inbox,
            neighbours,
            reassembly: Reassembly::new(config.max_message_bytes, config.frame_bytes, PARTIAL_TIMEOUT),
            counters,
            stats: TransportStats::default(),
            max_message_bytes: config.max_message_bytes,
            frame_bytes: config.frame_bytes,
            next_message,
            _token: token,
            _alive: alive,
            _frames: frames,
        })
    }

    /// This robot's node id.
    pub fn id(&self) -> NodeId {
        self.id
    }

    /// The counters so far.
    pub fn stats(&self) -> TransportStats {
        let mut s = self.stats.clone();
        self.counters.fill(&mut s);
        s.expired_partials = self.reassembly.expired;
        s
    }

    /// Closes the session (peers see this robot's token go at once).
    pub fn close(self) {
        // Closing is best effort: the process is about to exit or drop the session anyway.
        let _ = self.session.close().wait();
    }
}

impl Transport for ZenohTransport {
    fn neighbours(&self) -> BTreeSet<NodeId> {
        self.neighbours.lock().unwrap_or_else(PoisonError::into_inner).clone()
    }

    fn send(&mut self, to: NodeId, bytes: Vec<u8>) {
        if bytes.len() > self.max_message_bytes {
            self.stats.dropped_oversized += 1;
            return;
        }
        self.next_message = self.next_message.wrapping_add(1);
        self.outbox.send(to, split(self.next_message, &bytes, self.frame_bytes));
    }

    fn receive(&mut self) -> Vec<(NodeId, Vec<u8>)> {
        let now = Instant::now();
        let mut out = Vec::new();
        while let Ok((from, frame)) = self.inbox.try_recv() {
            match self.reassembly.push(from, &frame, now) {
                Assembled::Message(m) => {
                    self.stats.messages_received += 1;
                    out.push((from, m));
                }
                Assembled::Partial => {}
                Assembled::Rejected(_) => self.stats.rejected_frames += 1,
            }
        }
        out
    }
}
