//! Messages cut into frames no larger than a cap, and frames put back together: zenoh drops an
//! oversized message without an error, so nothing larger than the cap is ever handed to it.

use crate::NodeId;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// Bytes of a frame's header: a tag, the message's id, the frame's index and the frame count.
pub(crate) const HEADER: usize = 1 + 8 + 4 + 4;
const TAG: u8 = 0xC5;

/// Cuts `message` (number `id` of its sender) into frames of at most `chunk` bytes of data each.
pub(crate) fn split(id: u64, message: &[u8], chunk: usize) -> Vec<Vec<u8>> {
    let chunk = chunk.max(1);
    let count = message.len().div_ceil(chunk).max(1);
    (0..count)
        .map(|i| {
            let data = &message[(i * chunk).min(message.len())..((i + 1) * chunk).min(message.len())];
            let mut f = Vec::with_capacity(HEADER + data.len());
            f.push(TAG);
            f.extend_from_slice(&id.to_le_bytes());
            f.extend_from_slice(&(i as u32).to_le_bytes());
            f.extend_from_slice(&(count as u32).to_le_bytes());
            f.extend_from_slice(data);
            f
        })
        .collect()
}

/// What became of a received frame.
#[derive(Debug, PartialEq, Eq)]
pub(crate) enum Assembled {
    /// The frame completed a message.
    Message(Vec<u8>),
    /// More frames of its message are due.
    Partial,
    /// The frame is malformed, or its message would exceed the limit.
    Rejected(&'static str),
}

struct Partial {
    frames: Vec<Option<Vec<u8>>>,
    received: usize,
    bytes: usize,
    started: Instant,
}

/// Frames being put back together, per sender and message.
pub(crate) struct Reassembly {
    max_message_bytes: usize,
    chunk: usize,
    timeout: Duration,
    partial: BTreeMap<(NodeId, u64), Partial>,
    /// Partial messages dropped after `timeout` without their last frame.
    pub(crate) expired: u64,
}

/// Partial messages kept per sender; the oldest goes first.
const PARTIALS_PER_SENDER: usize = 16;

impl Reassembly {
    /// Messages up to `max_message_bytes`, in frames of at most `chunk` data bytes; a message
    /// still incomplete after `timeout` is dropped.
    pub(crate) fn new(max_message_bytes: usize, chunk: usize, timeout: Duration) -> Self {
        Reassembly { max_message_bytes, chunk, timeout, partial: BTreeMap::new(), expired: 0 }
    }

    /// Takes one frame from `from`.
    pub(crate) fn push(&mut self, from: NodeId, frame: &[u8], now: Instant) -> Assembled {
        if frame.len() < HEADER || frame[0] != TAG {
            return Assembled::Rejected("not a frame");
        }
        let word =
            |a: usize, b: usize| frame[a..b].iter().rev().fold(0u64, |acc, x| (acc << 8) | u64::from(*x));
        let (id, index, count) = (word(1, 9), word(9, 13) as usize, word(13, 17) as usize);
        let data = &frame[HEADER..];
        if count == 0 || index >= count || data.len() > self.chunk {
            return Assembled::Rejected("frame index, count or size out of range");
        }
        if count.saturating_sub(1).saturating_mul(self.chunk) >= self.max_message_bytes.max(1) {
            return Assembled::Rejected("message larger than the limit");
        }
        if count == 1 {
            return Assembled::Message(data.to_vec());
        }
        self.expire(now);
        if !self.partial.contains_key(&(from, id)) {
            let mine: Vec<(NodeId, u64)> = self.partial.keys().filter(|(f, _)| *f == from).copied().collect();
            if mine.len() >= PARTIALS_PER_SENDER
                && let Some(oldest) = mine.iter().min_by_key(|k| self.partial[k].started)
            {
                self.partial.remove(oldest);
                self.expired += 1;
            }
        }
        let p = self.partial.entry((from, id)).or_insert_with(|| Partial {
            frames: vec![None; count],
            received: 0,
            bytes: 0,
            started: now,
        });
        if p.frames.len() != count {
            return Assembled::Rejected("frame count differs from the message's other frames");
        }
        if p.frames[index].is_none() {
            p.bytes += data.len();
            if p.bytes > self.max_message_bytes {
                self.partial.remove(&(from, id));
                return Assembled::Rejected("message larger than the limit");
            }
            p.frames[index] = Some(data.to_vec());
            p.received += 1;
        }
        if p.received < count {
            return Assembled::Partial;
        }
        let p = self.partial.remove(&(from, id)).map(|p| p.frames).unwrap_or_default();
        Assembled::Message(p.into_iter().flatten().flatten().collect())
    }

    fn expire(&mut self, now: Instant) {
        let before = self.partial.len();
        let timeout = self.timeout;
        self.partial.retain(|_, p| now.duration_since(p.started) < timeout);
        self.expired += (before - self.partial.len()) as u64;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_reassemble_in_any_order_and_duplicates_are_harmless() {
        let message: Vec<u8> = (0..2500u32).map(|i| (i % 251) as u8).collect();
        let mut frames = split(7, &message, 1000);
        assert_eq!(frames.len(), 3);
        assert!(frames.iter().all(|f| f.len() <= HEADER + 1000));
        frames.swap(0, 2);
        frames.insert(1, frames[0].clone());
        let mut r = Reassembly::new(10_000, 1000, Duration::from_secs(5));
        let now = Instant::now();
        let out: Vec<Assembled> = frames.iter().map(|f| r.push(3, f, now)).collect();
        assert_eq!(out[..3], [Assembled::Partial, Assembled::Partial, Assembled::Partial]);
        assert_eq!(out[3], Assembled::Message(message));
        assert_eq!(r.push(3, &split(8, b"", 1000)[0], now), Assembled::Message(vec![]));
    }

    #[test]
    fn bad_frames_oversized_messages_and_stale_partials_are_refused() {
        let mut r = Reassembly::new(2000, 1000, Duration::from_secs(5));
        let now = Instant::now();
        assert!(matches!(r.push(1, b"short", now), Assembled::Rejected(_)));
        assert!(matches!(r.push(1, &split(1, &[0; 3000], 1000)[0], now), Assembled::Rejected(_)));
        assert!(matches!(r.push(1, &split(1, &[0; 10], 5)[0], now), Assembled::Partial));
        let mut wrong_count = split(1, &[0; 10], 4)[1].clone();
        wrong_count[0] = TAG;
        assert!(matches!(r.push(1, &wrong_count, now), Assembled::Rejected(_)));
        // The partial of message 1 expires; a frame of another message sweeps it.
        let later = now + Duration::from_secs(6);
        assert!(matches!(r.push(1, &split(2, &[0; 10], 5)[0], later), Assembled::Partial));
        assert_eq!(r.expired, 1);
    }
}
