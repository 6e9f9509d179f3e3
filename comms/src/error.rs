//! The one error type of this crate.

use crate::ids::NodeId;

/// What can go wrong encoding a message or handling a payload.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum CommsError {
    /// A message could not be serialised.
    #[error("cannot encode a message: {0}")]
    Encode(String),
    /// A payload is inconsistent, or does not belong to the origin that carries it.
    #[error("payload of node {origin}: {reason}")]
    InvalidPayload {
        /// The origin it was carried as.
        origin: NodeId,
        /// What is wrong.
        reason: String,
    },
    /// A delta does not fit the version it was made against (or the payload has no deltas).
    #[error("delta does not apply: {0}")]
    DeltaMismatch(String),
    /// A key or a roster is malformed or inconsistent.
    #[error("key: {0}")]
    Key(String),
    /// A transport's settings are invalid, or its session could not be opened.
    #[error("transport: {0}")]
    Config(String),
}
