//! What a robot process keeps on disk to resume after a crash: its slots and mission step, and
//! the live input it has read.

use crate::team::SlotMap;
use comms::{Node, NodeId, Version};
use slam2d::format::{RobotStream, write_atomic};
use std::path::{Path, PathBuf};

/// What a robot keeps on disk to resume after a crash: its mission step and its slots (with
/// their seals), in `state_NAME.bin` (postcard), written atomically.
#[derive(serde::Serialize, serde::Deserialize)]
pub(crate) struct RobotState {
    /// The mission step (tick) reached.
    pub(crate) tick: u64,
    /// The slots, with versions and seals.
    pub(crate) slots: Vec<(NodeId, Version, SlotMap, Vec<u8>)>,
}

impl RobotState {
    fn path(out: &Path, name: &str) -> PathBuf {
        out.join(format!("state_{name}.bin"))
    }

    pub(crate) fn load(out: &Path, name: &str) -> Result<Option<RobotState>, String> {
        let path = Self::path(out, name);
        match std::fs::read(&path) {
            Ok(bytes) => postcard::from_bytes(&bytes).map(Some).map_err(|e| {
                format!("{}: {e} (a damaged state file; remove it to start over)", path.display())
            }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(format!("{}: {e}", path.display())),
        }
    }

    pub(crate) fn save(out: &Path, name: &str, tick: u64, node: &Node<SlotMap>) -> Result<(), String> {
        let path = Self::path(out, name);
        let state = RobotState { tick, slots: node.sealed_slots() };
        let bytes = postcard::to_allocvec(&state).map_err(|e| e.to_string())?;
        write_atomic(&path, bytes).map_err(|e| format!("{}: {e}", path.display()))
    }
}

/// The live input read so far, appended to `input_NAME.g2o` (synced with every state write), and
/// read back into the stream on a restart.
pub(crate) struct InputLog {
    path: PathBuf,
    file: std::io::BufWriter<std::fs::File>,
}

impl InputLog {
    /// Opens the log, first replaying what an earlier run read into `stream`. A last line
    /// without its newline (cut by a crash) is dropped.
    pub(crate) fn open(
        out: &Path,
        name: &str,
        stream: Option<&mut RobotStream>,
        log: &mut impl FnMut(&str),
    ) -> Result<Self, String> {
        let path = out.join(format!("input_{name}.g2o"));
        let io = |e: std::io::Error| format!("{}: {e}", path.display());
        let mut kept = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
            Err(e) => return Err(io(e)),
        };
        if !kept.is_empty() && !kept.ends_with('\n') {
            kept.truncate(kept.rfind('\n').map_or(0, |i| i + 1));
        }
        if let Some(stream) = stream
            && !kept.is_empty()
        {
            let n = kept.lines().filter(|l| stream.push(l).is_ok()).count();
            log(&format!("{name}: resumed {n} input lines from {}", path.display()));
        }
        // Rewrite it whole (without a cut last line), then append.
        write_atomic(&path, &kept).map_err(io)?;
        let file = std::fs::OpenOptions::new().append(true).open(&path).map_err(io)?;
        Ok(InputLog { path, file: std::io::BufWriter::new(file) })
    }

    pub(crate) fn push(&mut self, line: &str) -> Result<(), String> {
        use std::io::Write as _;
        writeln!(self.file, "{line}").map_err(|e| format!("{}: {e}", self.path.display()))
    }

    pub(crate) fn sync(&mut self) -> Result<(), String> {
        use std::io::Write as _;
        self.file
            .flush()
            .and_then(|()| self.file.get_ref().sync_data())
            .map_err(|e| format!("{}: {e}", self.path.display()))
    }
}
