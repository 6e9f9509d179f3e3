//! The team file: the roster every robot process shares (each robot's name, node id, endpoints
//! and public key), in TOML.

use comms::{NodeId, PublicKey};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// A team: its name and its robots.
///
/// ```toml
/// team = "box"
///
/// [[robot]]
/// name = "r0"
/// id = 0
/// endpoints = ["tcp/127.0.0.1:7447"]
/// public_key = "3b6a27bcceb6a42d62a3a8d02a6f0d73653215771de243a63ac048a18b59da29"
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TeamFile {
    /// The team's name (the first part of every zenoh key).
    pub team: String,
    /// The robots, their ids 0, 1, … in any order.
    #[serde(rename = "robot")]
    pub robots: Vec<TeamMember>,
}

/// One robot of the team file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TeamMember {
    /// Its name, as its robot file's (`robot_<NAME>.g2o`).
    pub name: String,
    /// Its node id.
    pub id: NodeId,
    /// Where it listens (`tcp/HOST:PORT`, or `tls/HOST:PORT` for mutual TLS).
    pub endpoints: Vec<String>,
    /// Its ed25519 public key, 64 hex digits: the seals of its maps are checked against it.
    pub public_key: String,
}

impl TeamFile {
    /// Reads and checks a team file.
    ///
    /// # Errors
    /// A message naming the file and what is wrong (TOML syntax with its line, a duplicate
    /// name or id, ids not 0..n, a malformed key or name, a robot without endpoints).
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let team: TeamFile = toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        team.check().map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(team)
    }

    /// Writes the team file.
    ///
    /// # Errors
    /// The I/O error, naming the file.
    pub fn write(&self, path: &Path) -> Result<(), String> {
        let text = toml::to_string_pretty(self).map_err(|e| e.to_string())?;
        let text =
            format!("# cfgslam team file: every robot process of the team reads the same one.\n{text}");
        slam2d::format::write_atomic(path, &text).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// Checks the roster.
    ///
    /// # Errors
    /// What is wrong, naming the robot.
    pub fn check(&self) -> Result<(), String> {
        if self.robots.is_empty() {
            return Err("no [[robot]] entries".into());
        }
        let mut ids = BTreeMap::new();
        let mut names = BTreeMap::new();
        for r in &self.robots {
            if !slam2d::format::valid_robot_name(&r.name) {
                return Err(format!("robot {:?}: a name is 1-64 of [A-Za-z0-9_-]", r.name));
            }
            if names.insert(r.name.as_str(), r.id).is_some() {
                return Err(format!("robot {}: listed twice", r.name));
            }
            if let Some(other) = ids.insert(r.id, r.name.as_str()) {
                return Err(format!("robots {other} and {} share id {}", r.name, r.id));
            }
            if r.endpoints.is_empty() {
                return Err(format!("robot {}: no endpoints", r.name));
            }
            PublicKey::from_hex(&r.public_key).map_err(|e| format!("robot {}: public_key: {e}", r.name))?;
        }
        if ids.keys().copied().ne(0..self.robots.len() as NodeId) {
            return Err(format!("robot ids must be 0..{} (each once)", self.robots.len()));
        }
        Ok(())
    }

    /// The robot called `name`.
    ///
    /// # Errors
    /// The names the team has.
    pub fn member(&self, name: &str) -> Result<&TeamMember, String> {
        self.robots.iter().find(|r| r.name == name).ok_or_else(|| {
            let known: Vec<&str> = self.robots.iter().map(|r| r.name.as_str()).collect();
            format!("no robot {name:?} in the team (it has {})", known.join(", "))
        })
    }

    /// Robot names in node-id order.
    pub fn names(&self) -> Vec<String> {
        let mut r: Vec<&TeamMember> = self.robots.iter().collect();
        r.sort_by_key(|m| m.id);
        r.into_iter().map(|m| m.name.clone()).collect()
    }

    /// Every robot's public key, by node id.
    pub fn roster(&self) -> BTreeMap<NodeId, PublicKey> {
        // Checked on load; a key that does not parse is left out (its seals never pass).
        self.robots.iter().filter_map(|r| Some((r.id, PublicKey::from_hex(&r.public_key).ok()?))).collect()
    }
}
