//! Benchmark `path_search` (being written).
fn main() {}
