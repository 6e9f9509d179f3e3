//! A robot's work in a run: each condensation and merge, when it ran and how long it took.

use serde::Serialize;

/// One condensation or merge of a robot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Work {
    /// The tick it ran at.
    pub tick: u64,
    /// Seconds it took.
    pub seconds: f64,
    /// What it was.
    pub kind: WorkKind,
}

/// What a piece of a robot's work was.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum WorkKind {
    /// A condensation: a new version, or a feedback round's.
    Condensation,
    /// A merge of the maps in its slots.
    Merge,
}
