//! A synthetic fleet for the fleet roughness map: a shared road network whose truth is known
//! ([`network`], [`truth`]), vehicles driving random walks over it ([`vehicle`]), and the
//! real-time run that publishes their road segments over Zenoh ([`run`]) — one client session
//! per vehicle, on the keys a real gateway publishes on.
//!
//! **What is simulated and what is estimated**: a vehicle's segment values (class, Gd(n0), IRI,
//! waviness, position) are the simulator's segment summaries — the length-weighted truth of the
//! road driven plus an error like the estimator's, most of it shared by every vehicle on the
//! same road as the estimator's is (see [`reading`] and [`vehicle`]) — not the output of the
//! estimator running on a simulated quarter car. The network's IRI, though, is computed: from a
//! profile made by the estimator's ISO 8608 road generator, with the estimator's IRI. The
//! figures a map reaches on this fleet therefore test the map (matching, aggregation, scale)
//! under errors of the estimator's measured size and structure, not the estimator itself. `docs/fleet.md` has the measured figures.

pub mod network;
pub mod reading;
pub mod run;
pub mod truth;
pub mod vehicle;

pub use network::{Network, NetworkSpec, Road};
pub use reading::RoadReading;
pub use run::{FleetOptions, FleetReport, Progress, VehicleReport, run_fleet};
pub use truth::{TileTruth, tile_truth, truth_geojson, write_truth};
pub use vehicle::{SegmentTruth, Vehicle};

/// Why the fleet could not be made or run.
#[derive(Debug, thiserror::Error)]
pub enum FleetError {
    /// The network could not be generated.
    #[error("road network: {0}")]
    Network(String),
    /// A bad option.
    #[error("fleet options: {0}")]
    Options(String),
    /// Zenoh refused something (the message names what).
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// A file could not be read or written.
    #[error("{0}")]
    Io(String),
}
