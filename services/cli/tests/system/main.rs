//! The system tests of `roadprof`: real processes (the `roadprof` binary Cargo builds for the
//! tests, its services, routers and maps), real iceoryx2 shared memory, real Zenoh sessions
//! and real HTTP clients. One test binary for all of them, so the helpers in [`common`] and the
//! heavy dependencies are compiled and linked once; each module is one area.
//!
//! Run one area with `cargo test -p roadprof --test system <module>::`, e.g. `map::`.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a failed unwrap is a failed test

mod common;

mod cli;
mod corners;
mod fleet;
mod gateway;
mod headline;
mod iri;
mod map;
mod pipeline;
mod report;
mod segments;
mod vehicle;
mod zenoh_tls;
