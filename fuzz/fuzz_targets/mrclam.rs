//! Fuzz target `mrclam`: see `tests::fuzzing::mrclam`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| tests::fuzzing::run("mrclam", data));
