//! `IriMeter::push` allocates nothing, the lead-in included: run under a counting global
//! allocator that counts per thread (the test harness's own threads may allocate meanwhile).
#![allow(clippy::unwrap_used)]

use roadprof_estimator::alloc_count::{CountingAllocator, thread_allocations};
use roadprof_estimator::iri::IriMeter;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn iri_meter_push_never_allocates() {
    let dx = 0.02;
    let mut meter = IriMeter::new(dx, 0.0, 10.0).unwrap();
    let mut segments = 0u32;
    let mut iri_sum = 0.0;
    let before = thread_allocations();
    for i in 0..50_000 {
        let x = i as f64 * dx;
        let z = 0.004 * (x / 2.3).sin() + 0.001 * (x / 0.61).sin();
        meter
            .push(z, &mut |s| {
                segments += 1;
                iri_sum += s.iri_m_per_km;
            })
            .unwrap();
    }
    let allocations = thread_allocations() - before;
    assert_eq!(allocations, 0);
    assert_eq!(
        segments, 99,
        "1000 m in 10 m segments, the last one held until finish"
    );
    assert!(iri_sum > 0.0);
}
