#![no_main]
//! Fuzz target: see `flow_docking::fuzzing::params_yaml` for the input layout and the properties checked.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| flow_docking::fuzzing::params_yaml(data));
