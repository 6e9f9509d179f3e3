//! Fuzz target `dlr`: see `tests::fuzzing::dlr`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| tests::fuzzing::run("dlr", data));
