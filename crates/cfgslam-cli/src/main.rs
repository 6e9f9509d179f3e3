//! The `cfgslam` command (work in progress).

fn main() {}
