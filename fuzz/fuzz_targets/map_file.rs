//! Fuzz target `map_file`: see `tests::fuzzing::map_file`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| tests::fuzzing::run("map_file", data));
