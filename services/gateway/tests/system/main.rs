//! The gateway's integration tests in one test binary (Zenoh, axum and tokio are linked once):
//! its Zenoh side with a real client (`zenoh_side`), the deploy files against the gateway
//! (`deploy`), and property tests of the settings JSON (`properties`).
//!
//! One area: `cargo test -p roadprof-gateway --test system zenoh_side::`.

mod deploy;
mod properties;
mod zenoh_side;
