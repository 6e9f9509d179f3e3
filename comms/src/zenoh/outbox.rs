//! One send queue and one sending thread per peer: a put that blocks (a frozen or slow peer,
//! `Block` congestion control) holds up only that peer's queue, never the robot's own loop.

use super::stats::Counters;
use crate::NodeId;
use ::zenoh::Wait;
use ::zenoh::qos::CongestionControl;
use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::mpsc::{SyncSender, TrySendError, sync_channel};

/// The send queues, by peer.
pub(crate) struct Outbox {
    session: ::zenoh::Session,
    prefix: String,
    own: NodeId,
    capacity: usize,
    queues: BTreeMap<NodeId, SyncSender<Vec<Vec<u8>>>>,
    counters: Arc<Counters>,
}

impl Outbox {
    pub(crate) fn new(
        session: ::zenoh::Session,
        prefix: String,
        own: NodeId,
        capacity: usize,
        counters: Arc<Counters>,
    ) -> Self {
        Outbox { session, prefix, own, capacity, queues: BTreeMap::new(), counters }
    }

    /// Queues the frames of one message to `to`; drops them (counted) when `to`'s queue is full.
    pub(crate) fn send(&mut self, to: NodeId, frames: Vec<Vec<u8>>) {
        let queue = self.queues.entry(to).or_insert_with(|| {
            let (tx, rx) = sync_channel::<Vec<Vec<u8>>>(self.capacity);
            let session = self.session.clone();
            let key = format!("{}/to/{to}/from/{}", self.prefix, self.own);
            let counters = self.counters.clone();
            std::thread::spawn(move || {
                // Ends when the outbox (the sender side) is dropped.
                while let Ok(frames) = rx.recv() {
                    for f in frames {
                        let n = f.len() as u64;
                        match session.put(&key, f).congestion_control(CongestionControl::Block).wait() {
                            Ok(()) => counters.sent(n),
                            Err(_) => counters.send_error(),
                        }
                    }
                    counters.message_sent();
                }
            });
            tx
        });
        match queue.try_send(frames) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => self.counters.queue_full(),
            Err(TrySendError::Disconnected(_)) => {
                self.queues.remove(&to);
                self.counters.send_error();
            }
        }
    }
}
