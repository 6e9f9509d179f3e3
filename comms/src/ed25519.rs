//! Ed25519 seals: each robot signs (origin, version, SHA-256 of the payload) with its own key,
//! and checks everyone else's against the team's roster of public keys.

use crate::{Authenticator, CommsError, NodeId, Version};
use ed25519_dalek::{Signature, Signer, SigningKey, Verifier, VerifyingKey};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;

/// What a seal signs: a domain tag, the origin, the version and the payload's digest.
fn sealed_message(origin: NodeId, version: Version, bytes: &[u8]) -> Vec<u8> {
    let mut m = Vec::with_capacity(16 + 4 + 8 + 32);
    m.extend_from_slice(b"cfgslam-seal-v1\0");
    m.extend_from_slice(&origin.to_le_bytes());
    m.extend_from_slice(&version.to_le_bytes());
    m.extend_from_slice(&Sha256::digest(bytes));
    m
}

/// Seals with a node's ed25519 key and checks seals against a roster of public keys.
pub struct Ed25519Seals {
    own: NodeId,
    key: SigningKey,
    roster: BTreeMap<NodeId, VerifyingKey>,
}

impl Ed25519Seals {
    /// Node `own` with its secret `key`, checking the seals of the nodes in `roster`.
    ///
    /// # Errors
    /// [`CommsError::Key`] when the roster's key for `own` is not the public half of `key`.
    pub fn new(own: NodeId, key: SecretKey, roster: BTreeMap<NodeId, PublicKey>) -> Result<Self, CommsError> {
        let key = SigningKey::from_bytes(&key.0);
        let mut keys = BTreeMap::new();
        for (id, p) in roster {
            let k = VerifyingKey::from_bytes(&p.0)
                .map_err(|e| CommsError::Key(format!("public key of node {id}: {e}")))?;
            keys.insert(id, k);
        }
        if let Some(mine) = keys.get(&own)
            && *mine != key.verifying_key()
        {
            return Err(CommsError::Key(format!(
                "the roster's public key of node {own} is not the public half of this secret key"
            )));
        }
        Ok(Ed25519Seals { own, key, roster: keys })
    }
}

impl Authenticator for Ed25519Seals {
    fn seal(&self, origin: NodeId, version: Version, bytes: &[u8]) -> Vec<u8> {
        debug_assert_eq!(origin, self.own);
        self.key.sign(&sealed_message(origin, version, bytes)).to_bytes().to_vec()
    }

    fn verify(&self, origin: NodeId, version: Version, bytes: &[u8], seal: &[u8]) -> Result<(), String> {
        let key = self.roster.get(&origin).ok_or_else(|| format!("node {origin} is not in the roster"))?;
        let signature = Signature::from_slice(seal).map_err(|_| format!("seal of {} bytes", seal.len()))?;
        key.verify(&sealed_message(origin, version, bytes), &signature)
            .map_err(|_| format!("bad signature on node {origin}'s version {version}"))
    }
}

/// An ed25519 secret key (32 bytes; written as 64 hex digits).
#[derive(Clone, PartialEq, Eq)]
pub struct SecretKey(pub [u8; 32]);

/// An ed25519 public key (32 bytes; written as 64 hex digits).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PublicKey(pub [u8; 32]);

impl std::fmt::Debug for SecretKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SecretKey(..)")
    }
}

impl SecretKey {
    /// The key made from 32 random bytes.
    pub fn from_seed(seed: [u8; 32]) -> Self {
        SecretKey(seed)
    }

    /// Its public half.
    pub fn public(&self) -> PublicKey {
        PublicKey(SigningKey::from_bytes(&self.0).verifying_key().to_bytes())
    }

    /// Parses 64 hex digits (surrounding whitespace ignored).
    ///
    /// # Errors
    /// [`CommsError::Key`] saying what is wrong.
    pub fn from_hex(text: &str) -> Result<Self, CommsError> {
        parse_hex32(text).map(SecretKey)
    }

    /// 64 hex digits.
    pub fn to_hex(&self) -> String {
        to_hex(&self.0)
    }
}

impl PublicKey {
    /// Parses 64 hex digits (surrounding whitespace ignored).
    ///
    /// # Errors
    /// [`CommsError::Key`] saying what is wrong.
    pub fn from_hex(text: &str) -> Result<Self, CommsError> {
        let bytes = parse_hex32(text)?;
        VerifyingKey::from_bytes(&bytes)
            .map_err(|e| CommsError::Key(format!("not an ed25519 public key: {e}")))?;
        Ok(PublicKey(bytes))
    }

    /// 64 hex digits.
    pub fn to_hex(&self) -> String {
        to_hex(&self.0)
    }
}

fn to_hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn parse_hex32(text: &str) -> Result<[u8; 32], CommsError> {
    let t = text.trim();
    if t.len() != 64 {
        return Err(CommsError::Key(format!("a key is 64 hex digits, found {} characters", t.len())));
    }
    let mut out = [0u8; 32];
    for (i, o) in out.iter_mut().enumerate() {
        *o = u8::from_str_radix(&t[2 * i..2 * i + 2], 16).map_err(|_| {
            CommsError::Key(format!("{:?} at digit {} is not hex", &t[2 * i..2 * i + 2], 2 * i))
        })?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seals(own: NodeId, seeds: &[[u8; 32]]) -> Ed25519Seals {
        let roster = seeds.iter().enumerate().map(|(i, s)| (i as NodeId, SecretKey(*s).public())).collect();
        Ed25519Seals::new(own, SecretKey(seeds[own as usize]), roster).unwrap()
    }

    #[test]
    fn a_seal_passes_only_for_its_origin_version_and_bytes() {
        let seeds = [[1u8; 32], [2u8; 32]];
        let (a, b) = (seals(0, &seeds), seals(1, &seeds));
        let s = a.seal(0, 7, b"map");
        assert_eq!(b.verify(0, 7, b"map", &s), Ok(()));
        assert!(b.verify(0, 8, b"map", &s).is_err(), "re-stamped");
        assert!(b.verify(0, 7, b"maq", &s).is_err(), "altered");
        assert!(b.verify(1, 7, b"map", &s).is_err(), "claimed by another origin");
        assert!(b.verify(0, 7, b"map", &s[..63]).is_err(), "truncated");
        assert!(b.verify(5, 7, b"map", &s).is_err(), "not in the roster");
    }

    #[test]
    fn keys_round_trip_through_hex_and_a_wrong_roster_is_refused() {
        let k = SecretKey([9u8; 32]);
        assert_eq!(SecretKey::from_hex(&k.to_hex()).unwrap(), k);
        assert_eq!(PublicKey::from_hex(&k.public().to_hex()).unwrap(), k.public());
        assert!(SecretKey::from_hex("zz").is_err());
        assert!(PublicKey::from_hex(&"g".repeat(64)).is_err());
        let roster = [(0, SecretKey([3u8; 32]).public())].into();
        assert!(matches!(Ed25519Seals::new(0, k, roster), Err(CommsError::Key(_))));
    }
}
