//! Benchmark `barrier_mpc` (being written).
fn main() {}
