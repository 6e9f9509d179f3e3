//! What slots hold: the payload trait, node ids and versions.

use crate::CommsError;
use crate::ids::NodeId;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// What slots hold.
pub trait Payload: Clone + Serialize + DeserializeOwned {
    /// What [`Payload::delta`] produces: `()` for a payload that always travels whole.
    type Delta: Clone + std::fmt::Debug + PartialEq + Serialize + DeserializeOwned;

    /// Checks a received payload's internal consistency (sizes, finiteness), and that it belongs
    /// to `origin`; an `Err` rejects it.
    ///
    /// # Errors
    /// [`CommsError::InvalidPayload`] saying what is inconsistent.
    fn validate(&self, origin: NodeId) -> Result<(), CommsError> {
        let _ = origin;
        Ok(())
    }

    /// `self` described against `base`, an older version of the same origin's payload, when that
    /// is worth sending instead of `self` whole (default: never).
    fn delta(&self, base: &Self) -> Option<Self::Delta> {
        let _ = base;
        None
    }

    /// Rebuilds the payload from `base` and a delta made against it; the result must equal the
    /// sender's payload exactly.
    ///
    /// # Errors
    /// [`CommsError::DeltaMismatch`] for a delta that does not fit `base`.
    fn apply_delta(base: &Self, delta: &Self::Delta) -> Result<Self, CommsError> {
        let _ = (base, delta);
        Err(CommsError::DeltaMismatch("this payload has no deltas".into()))
    }
}
