//! Fuzz target `victoria_park`: see `tests::fuzzing::victoria_park`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| tests::fuzzing::run("victoria_park", data));
