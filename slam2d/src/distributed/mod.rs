//! The paper's method (section II-C): each robot condenses its own measurements into a
//! *contributed map*, and any robot merges the contributed maps it holds into a global map by
//! solving a constrained factor graph.
//!
//! **Local module** ([`condense`]): optimise the robot's graph in its own frame (its `FIX` pose
//! held), relinearise at the optimum `X*`, and partially eliminate every variable that is not
//! shared (by default: all poses). What remains is the exact Gaussian density on the shared
//! variables implied by everything the robot measured: `‖R_r (s − s*) − d_r‖²`, with `R_r` dense
//! upper triangular ([`ContributedMap`]).
//!
//! **Global module** ([`merge`]): from any set of contributed maps (newest version per robot),
//! build the graph of the paper's Fig. 3c: a base frame `T^r` per robot (the global origin in
//! `r`'s frame), a global landmark `l_j` for every landmark in any map, the robot's copies `l^r_j`
//! under its condensed factor, the hard constraint `T^r ⊕ l_j = l^r_j` for each (robot,
//! landmark) ([`FrameConstraint`], eq. 4), `shared.g2o`'s factors once, and the anchor's `T` held
//! at the identity. The base frames are initialised by closed-form alignment
//! ([`crate::score::initialise_base_frames`]); the problem is solved by [`sqp`] (direct
//! elimination by default). Robots sharing fewer than two landmarks with the rest are left out
//! and named.
//!
//! | file | what it holds |
//! |---|---|
//! | `map` | [`ContributedMap`], [`MapFactor`], [`SharedVariable`]: the density a robot sends |
//! | `sighting` | [`Sighting`]: a landmark measurement carried as it was measured |
//! | `keyframes` | [`Keyframes`], [`Partition`]: which own poses a map keeps (sparse maps) |
//! | `relinearise` | [`Relinearise`]: when a segment keeps its old factor |
//! | `options` | [`LocalOptions`], [`MergeOptions`], [`DistributedOptions`]: settings and defaults |
//! | `condensation` | [`Condensation`], [`Support`]: what the local module returns |
//! | `density` | partial elimination into dense or per-segment factors |
//! | `kept_factors` | a previous version's factors reused where the point holds |
//! | `kept_information` | a previous version's information with a new gradient |
//! | `single_precision` | information rounded to 32-bit floats, gradients kept |
//! | `held` | [`coverage`] and condensations that hold back the newest segments |
//! | `condense` | [`condense`], [`condense_after`]: the local module (its graph: [`local_graph`]) |
//! | `window` | a mission's later versions solving and condensing only what is new |
//! | `feedback` | [`recondense`]: relinearisation with global feedback |
//! | `frame_constraint` | [`FrameConstraint`]: `T^r ⊕ l_j = l^r_j` (eq. 4) |
//! | `merge_result` | [`MergeResult`], [`CopyTest`]: what the global module returns |
//! | `plan` | the set-up both formulations of the merge share |
//! | `global_graph` | one SQP solve of the constrained global graph; [`map_factors`] |
//! | `associations` | [`landmark_marginals`] and the release of wrong associations |
//! | `merge` | [`merge`], [`merge_step`]: the global module |
//! | `substitution` | [`merge_by_substitution`]: the same optimum without constraints |
//! | `parallel` | independent robots' work on several threads, results in robot order |
//! | `solve` | [`solve_distributed`]: every robot condensed and merged offline |

mod associations;
mod condensation;
mod condense;
mod consensus;
mod density;
mod feedback;
mod frame_constraint;
mod global_graph;
mod held;
mod kept_factors;
mod kept_information;
mod keyframes;
mod map;
mod merge;
mod merge_result;
mod options;
mod own_graph;
mod parallel;
mod plan;
mod refit;
mod relinearise;
mod sighting;
mod single_precision;
mod solve;
mod substitution;
mod window;

pub use crate::graph::local_graph;
pub use associations::landmark_marginals;
pub use condensation::{Condensation, Support};
pub use condense::{condense, condense_after};
pub use feedback::{recondense, recondense_releasing};
pub use frame_constraint::FrameConstraint;
pub use global_graph::{map_factors, origin_key};
pub use held::coverage;
pub use keyframes::{Keyframes, Partition};
pub use map::{ContributedMap, MapFactor, SharedVariable};
pub use merge::{merge, merge_after, merge_covariances, merge_in, merge_step, merge_step_in};
pub use merge_result::{CopyTest, MergeReport, MergeResult};
pub use options::{
    COARSE_FIRST_MERGE, COARSE_FIRST_SOLVE, DistributedOptions, FEEDBACK_KEEP, KEEP_INFORMATION,
    LocalOptions, MergeMethod, MergeOptions, REFIT_BELOW, association_threshold,
};
pub use relinearise::Relinearise;
pub use sighting::Sighting;
pub use solve::{DistributedSolution, RoundTime, placed_trajectories, solve_distributed};
pub use substitution::merge_by_substitution;
