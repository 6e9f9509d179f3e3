//! Fuzz target `node_receive`: see `tests::fuzzing::node_receive`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| tests::fuzzing::run("node_receive", data));
