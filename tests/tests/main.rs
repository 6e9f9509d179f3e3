//! Cross-crate tests, one binary.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

mod asynchronous;
mod combinations;
mod covariances;
mod datasets;
mod degenerate;
mod deltas;
mod distributed;
mod feedback;
mod fuzz_regressions;
mod mrclam;
mod reference;
mod robust;
mod sparse;
mod window;
