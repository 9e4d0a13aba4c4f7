//! Benchmark `service` (being written).
fn main() {}
