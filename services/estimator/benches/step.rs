//! Criterion benchmarks of the per-sample estimator step (filled in by the observer work).
fn main() {}
