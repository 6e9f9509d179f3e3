//! Fuzz target `robot_file`: see `tests::fuzzing::robot_file`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| tests::fuzzing::run("robot_file", data));
