//! Real data sets converted into scenarios (docs/FORMAT.md).
//!
//! - [`mrclam`]: the UTIAS multi-robot data sets, one robot file per robot.
//! - [`victoria_park`] and [`dlr`]: single-vehicle data sets, read into a [`Chain`] and cut into
//!   consecutive segments, one robot each ([`Chain::split`]), to be merged as a team.
//! - [`g2o`]: a plain g2o 2D pose graph (Intel, M3500, ...) as one robot's file.

pub mod chain;
pub mod dlr;
pub mod g2o;
pub mod mrclam;
pub mod split_ids;
pub mod victoria_park;

pub use chain::{Chain, Segment, Split, Step};
pub use dlr::{DLR_MISASSOCIATED, DlrOptions, parse_dlr, parse_dlr_reference, with_reference};
pub use g2o::{PoseGraph, parse_g2o};
pub use split_ids::{SplitId, split_by_reference};
pub use victoria_park::{VictoriaParkOptions, parse_victoria_park};
