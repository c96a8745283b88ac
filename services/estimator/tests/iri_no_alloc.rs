//! `IriMeter::push` allocates nothing, the lead-in included: run under a counting global
//! allocator that counts per thread (the test harness's own threads may allocate meanwhile).
#![allow(unsafe_code)] // a GlobalAlloc wrapper is unsafe by signature; it only forwards to System.
#![allow(clippy::unwrap_used)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use roadprof_estimator::iri::IriMeter;

struct Counting;
thread_local! {
    /// Allocations made by this thread (const-initialised: reading it allocates nothing).
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
}

fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn iri_meter_push_never_allocates() {
    let dx = 0.02;
    let mut meter = IriMeter::new(dx, 0.0, 10.0).unwrap();
    let mut segments = 0u32;
    let mut iri_sum = 0.0;
    let before = allocations();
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
    let allocations = allocations() - before;
    assert_eq!(allocations, 0);
    assert_eq!(
        segments, 99,
        "1000 m in 10 m segments, the last one held until finish"
    );
    assert!(iri_sum > 0.0);
}
