//! Benchmark `intercept` (being written).
fn main() {}
