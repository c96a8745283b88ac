//! Simulation: roads, speed profiles, the quarter car and the named test drives.
//!
//! What a drive is made of, from the ground up: a spatial ISO 8608 road ([`RoadSpec`] →
//! [`Road`]), a [`SpeedProfile`] and temporal-only roads ([`DriveRoadSpec`] → [`DriveRoad`]:
//! the road as the tyre sees it in time), the two-mass quarter car integrated by RK4
//! ([`simulate`], [`DriveSimulator`]) and the named drives of the paper's experiments
//! ([`build_scenario`]). [`Rng`] is the deterministic generator all of them draw from, so a seed
//! gives the same drive on every machine.
//!
//! [`Route`] gives the simulated car a position: a lat/lon polyline driven along the odometer.
//!
//! [`road_ifft`] is an independent road generator (any waviness, Gd(n0) anywhere in a class,
//! potholes, bumps and joints) kept as its own module on purpose: the real-world robustness
//! suite judges the estimator on roads it was not developed against, in a vocabulary of its own.

pub(crate) mod quarter_car;
pub(crate) mod rng;
pub(crate) mod road;
pub mod road_ifft;
pub(crate) mod route;
pub(crate) mod scenario;
pub(crate) mod speed;

pub use quarter_car::{
    DamperModel, DampingSchedule, DriveSimulator, NOISE_CHANNELS, RoadInput, SimulationOptions,
    collect, simulate,
};
pub use rng::Rng;
pub use road::{
    DEFAULT_DX_M, DEFAULT_TRANSITION_M, GdChoice, Road, RoadFeature, RoadPiece, RoadSpec,
    WAVINESS_RANGE,
};
pub use route::{DEFAULT_ROUTE, EARTH_RADIUS_M, Route, RouteDriver, great_circle_m};
pub use scenario::{
    MAX_EVENTS_PER_KM, SCENARIO_NAMES, ScenarioOptions, ScenarioSpec, build_scenario,
    build_scenario_with,
};
pub use speed::{
    DriveRoad, DriveRoadSpec, KMH_TO_MPS, SpeedProfile, TemporalRoad, TemporalRoadSpec,
};
