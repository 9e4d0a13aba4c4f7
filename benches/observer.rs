//! Benchmark `observer` (being written).
fn main() {}
