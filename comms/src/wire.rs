//! Messages as they travel: a versioned postcard envelope, size-limited and validated on receipt.

use crate::{CommsError, NodeId, Payload, Version};
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;

/// The wire format's version (the envelope's and its payloads' encoding; 4 since maps carry
/// single-precision information); a message with another is rejected.
pub const PROTOCOL_VERSION: u16 = 4;

/// A slot's content on the wire: whole, or as a delta against an older version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(bound = "")]
pub enum Body<P: Payload> {
    /// The payload itself.
    Full(P),
    /// What changed since version `base` ([`Payload::delta`]).
    Delta {
        /// The version the delta was made against.
        base: Version,
        /// The delta.
        delta: P::Delta,
    },
}

/// One slot's content on the wire.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(bound = "")]
pub struct Entry<P: Payload> {
    /// Whose payload.
    pub origin: NodeId,
    /// Its version.
    pub version: Version,
    /// The payload, whole or as a delta.
    pub body: Body<P>,
    /// The origin's seal over (origin, version, payload) ([`Authenticator`](crate::Authenticator));
    /// empty when the origin seals nothing.
    pub seal: Vec<u8>,
}

/// A protocol message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(bound = "")]
pub enum Message<P: Payload> {
    /// "My slots hold these versions."
    Announce {
        /// The sender.
        sender: NodeId,
        /// (origin, version) per slot.
        slots: Vec<(NodeId, Version)>,
        /// The sender's neighbours now: their own maps reach it directly, so others need not
        /// relay them.
        neighbours: Vec<NodeId>,
    },
    /// "Here is everything I hold that is newer than what you announced."
    Transfer {
        /// The sender.
        sender: NodeId,
        /// The payloads.
        maps: Vec<Entry<P>>,
    },
    /// "Send me these origins' payloads whole": a delta arrived against a version the sender no
    /// longer holds.
    Request {
        /// The sender.
        sender: NodeId,
        /// The origins wanted.
        origins: Vec<NodeId>,
    },
}

#[derive(Serialize, Deserialize)]
#[serde(bound = "")]
struct Envelope<P: Payload> {
    protocol: u16,
    message: Message<P>,
}

/// Why a received message was rejected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum Rejection {
    /// Larger than the configured limit.
    #[error("message of {0} bytes exceeds the limit")]
    Oversized(usize),
    /// Not decodable (malformed or truncated).
    #[error("malformed message: {0}")]
    Malformed(String),
    /// Another protocol version.
    #[error("protocol version {0}, expected {PROTOCOL_VERSION}")]
    WrongProtocol(u16),
    /// Decodable but inconsistent (sender mismatch, duplicate origins, invalid payload, an
    /// attempt to overwrite the receiver's own slot).
    #[error("inconsistent message: {0}")]
    Inconsistent(String),
}

/// Encodes a message in its versioned envelope.
///
/// # Errors
/// [`CommsError::Encode`] if serialisation fails.
pub fn encode<P: Payload>(message: &Message<P>) -> Result<Vec<u8>, CommsError> {
    postcard::to_allocvec(&Envelope { protocol: PROTOCOL_VERSION, message: message.clone() })
        .map_err(|e| CommsError::Encode(e.to_string()))
}

/// Decodes and validates a message received from `from`.
///
/// # Errors
/// The [`Rejection`].
pub fn decode<P: Payload>(bytes: &[u8], from: NodeId, max_bytes: usize) -> Result<Message<P>, Rejection> {
    if bytes.len() > max_bytes {
        return Err(Rejection::Oversized(bytes.len()));
    }
    let (env, rest): (Envelope<P>, &[u8]) =
        postcard::take_from_bytes(bytes).map_err(|e| Rejection::Malformed(e.to_string()))?;
    if !rest.is_empty() {
        return Err(Rejection::Malformed(format!("{} trailing bytes", rest.len())));
    }
    if env.protocol != PROTOCOL_VERSION {
        return Err(Rejection::WrongProtocol(env.protocol));
    }
    let mut seen = BTreeSet::new();
    match &env.message {
        Message::Announce { sender, slots, .. } => {
            if *sender != from {
                return Err(Rejection::Inconsistent(format!("announce from {from} claims sender {sender}")));
            }
            for (o, _) in slots {
                if !seen.insert(*o) {
                    return Err(Rejection::Inconsistent(format!("origin {o} announced twice")));
                }
            }
        }
        Message::Transfer { sender, maps } => {
            if *sender != from {
                return Err(Rejection::Inconsistent(format!("transfer from {from} claims sender {sender}")));
            }
            for e in maps {
                if !seen.insert(e.origin) {
                    return Err(Rejection::Inconsistent(format!("origin {} transferred twice", e.origin)));
                }
                match &e.body {
                    Body::Full(p) => {
                        p.validate(e.origin).map_err(|e| Rejection::Inconsistent(e.to_string()))?
                    }
                    Body::Delta { base, .. } if *base >= e.version => {
                        return Err(Rejection::Inconsistent(format!(
                            "delta of origin {} to version {} against version {base}",
                            e.origin, e.version
                        )));
                    }
                    // Validated once rebuilt.
                    Body::Delta { .. } => {}
                }
            }
        }
        Message::Request { sender, origins } => {
            if *sender != from {
                return Err(Rejection::Inconsistent(format!("request from {from} claims sender {sender}")));
            }
            for o in origins {
                if !seen.insert(*o) {
                    return Err(Rejection::Inconsistent(format!("origin {o} requested twice")));
                }
            }
        }
    }
    Ok(env.message)
}
