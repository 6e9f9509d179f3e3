//! Fuzz target `shared_file`: see `tests::fuzzing::shared_file`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| tests::fuzzing::run("shared_file", data));
