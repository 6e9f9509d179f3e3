//! What the transport counted: bytes and messages each way, and everything it had to drop.

use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicU64, Ordering};

/// The transport's counters, as [`ZenohTransport::stats`](super::ZenohTransport::stats) reports them.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TransportStats {
    /// Protocol messages handed to zenoh whole (all their frames put).
    pub messages_sent: u64,
    /// Frame bytes handed to zenoh (headers included).
    pub bytes_sent: u64,
    /// Protocol messages received whole (reassembled).
    pub messages_received: u64,
    /// Frame bytes received.
    pub bytes_received: u64,
    /// Messages dropped because the peer's send queue was full (a frozen or slow peer).
    pub dropped_queue_full: u64,
    /// Messages larger than the limit, refused at the sender.
    pub dropped_oversized: u64,
    /// Puts that zenoh refused.
    pub send_errors: u64,
    /// Frames that were malformed, or whose message would exceed the limit.
    pub rejected_frames: u64,
    /// Messages dropped incomplete (a frame never came).
    pub expired_partials: u64,
}

/// Counters shared with the sending threads and the subscriber's callback.
#[derive(Default)]
pub(crate) struct Counters {
    messages_sent: AtomicU64,
    bytes_sent: AtomicU64,
    bytes_received: AtomicU64,
    queue_full: AtomicU64,
    send_errors: AtomicU64,
}

impl Counters {
    pub(crate) fn sent(&self, bytes: u64) {
        self.bytes_sent.fetch_add(bytes, Ordering::Relaxed);
    }
    pub(crate) fn message_sent(&self) {
        self.messages_sent.fetch_add(1, Ordering::Relaxed);
    }
    pub(crate) fn received(&self, bytes: u64) {
        self.bytes_received.fetch_add(bytes, Ordering::Relaxed);
    }
    pub(crate) fn queue_full(&self) {
        self.queue_full.fetch_add(1, Ordering::Relaxed);
    }
    pub(crate) fn send_error(&self) {
        self.send_errors.fetch_add(1, Ordering::Relaxed);
    }
    /// The shared counters into `s`.
    pub(crate) fn fill(&self, s: &mut TransportStats) {
        s.messages_sent = self.messages_sent.load(Ordering::Relaxed);
        s.bytes_sent = self.bytes_sent.load(Ordering::Relaxed);
        s.bytes_received = self.bytes_received.load(Ordering::Relaxed);
        s.dropped_queue_full = self.queue_full.load(Ordering::Relaxed);
        s.send_errors = self.send_errors.load(Ordering::Relaxed);
    }
}
