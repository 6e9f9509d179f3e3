//! Who made a payload: seals that a node puts on its own payloads and checks on everyone else's.

use crate::{NodeId, Version};
use std::sync::Arc;

/// Seals a node's own payloads and checks the seals of the payloads it receives.
///
/// A seal covers the origin, the version and the payload's canonical bytes (its postcard
/// encoding), so it travels with the slot: a relay forwards the seal it received, a delta's
/// receiver checks the seal against the payload it rebuilt, and nobody but the origin can make a
/// seal that passes. With the feature `signing`, [`Ed25519Seals`](crate::Ed25519Seals) seals
/// with ed25519 signatures over a SHA-256 digest of the payload.
pub trait Authenticator: Send + Sync {
    /// The seal of this node's own payload `bytes` at `version` (`origin` is this node).
    fn seal(&self, origin: NodeId, version: Version, bytes: &[u8]) -> Vec<u8>;

    /// Checks the seal of `origin`'s payload `bytes` at `version`.
    ///
    /// # Errors
    /// Why the seal does not pass (unknown origin, malformed seal, wrong signature).
    fn verify(&self, origin: NodeId, version: Version, bytes: &[u8], seal: &[u8]) -> Result<(), String>;
}

/// A shared [`Authenticator`], as a [`Node`](crate::Node) holds it.
#[derive(Clone)]
pub(crate) struct Sealer(pub(crate) Arc<dyn Authenticator>);

impl std::fmt::Debug for Sealer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Sealer")
    }
}
