//! comms (work in progress).
