//! slam2d (work in progress).
