//! Helpers shared by the CLI's integration tests.

use slam2d::Scenario;
use std::ffi::OsStr;
use std::path::Path;
use std::process::Command;

/// Runs `cfgslam ARGS --out DIR` (a command that writes a scenario: `simulate`, `import`) and
/// loads what it wrote.
pub fn scenario_from<S: AsRef<OsStr>>(args: &[S], dir: &Path) -> Scenario {
    let out = Command::new(env!("CARGO_BIN_EXE_cfgslam")).args(args).arg("--out").arg(dir).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    Scenario::load(dir).unwrap()
}
