//! What the local module returns: a robot's contributed map and what it keeps for itself.

use super::map::ContributedMap;
use super::own_graph::OwnGraph;
use crate::graph::Fit;
use factorgraph::Values;
use std::sync::Arc;

/// A robot's condensation: its contributed map plus what the robot keeps for itself.
#[derive(Debug, Clone)]
pub struct Condensation {
    /// The contributed map.
    pub map: ContributedMap,
    /// The local optimum `X*` (poses and landmarks in the robot's frame).
    pub optimum: Values,
    /// The linearisation point of this condensation (`X*`, or a point from global feedback).
    pub point: Values,
    /// The Bayes net over the eliminated (private) variables given the shared ones.
    pub bayes_net: factorgraph::BayesNet,
    /// Error of the robot's graph at the linearisation point.
    pub local_error: f64,
    /// LM iterations.
    pub iterations: usize,
    /// Seconds spent (optimisation and partial elimination).
    pub seconds: f64,
    /// Raw measurement numbers of the robot (what the naive approach sends).
    pub raw_floats: usize,
    /// How many of the robot's measurements the map covers: all of them, unless
    /// [`LocalOptions::held_segments`](super::LocalOptions::held_segments) held back the newest segments'.
    pub covered: usize,
    /// Whether measurements were held back (then the next condensation keeps the keyframes this
    /// one published, whether it holds segments back or not).
    pub held_back: bool,
    /// For a sparse map, what each factor summarises, in factor order (empty for a dense map).
    pub supports: Vec<Support>,
    /// How well the local optimum `X*` explains the robot's data: a later condensation's
    /// optimum must continue it plausibly ([`Fit::admits`]).
    pub fit: Fit,
    /// Whether the optimiser's first start (warm or cold, [`LocalOptions::warm_start`](super::LocalOptions::warm_start)) gave an
    /// optimum the previous condensation's fit did not admit, so the other start was solved too
    /// and the lower error kept ([`condense_after`](super::condense_after)).
    pub retried: bool,
    /// Whether this condensation refitted the previous one (a feedback round by quasi-Newton,
    /// [`LocalOptions::refit_below`](super::LocalOptions::refit_below)) instead of condensing
    /// anew.
    pub refitted: bool,
    /// Whether this condensation solved only the robot's measurements new since the previous
    /// version, the poses before them held ([`LocalOptions::window`](super::LocalOptions::window)):
    /// its Bayes net and its new factors are of that part only, the previous version's factors
    /// stay, and a feedback round from it solves the robot's whole graph.
    pub windowed: bool,
    /// The robot's own graph as the feedback rounds linearise it, kept for the next round.
    pub(crate) own_graph: Option<Arc<OwnGraph>>,
}

/// What one factor of a sparse map summarises: the robot keeps it to decide whether the factor
/// of a later version can stay as it is.
#[derive(Debug, Clone)]
pub struct Support {
    /// Where every variable the factor depends on was linearised: its own and the private
    /// poses eliminated into it.
    pub point: Values,
    /// How many of the robot's measurements it summarises.
    pub measurements: usize,
    /// Where the factor's information `R` was computed, when that is not [`Support::point`]: the
    /// factor kept an earlier version's information with a new right-hand side
    /// ([`LocalOptions::keep_information`](super::LocalOptions::keep_information)).
    pub information: Option<Values>,
}
