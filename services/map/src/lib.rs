//! The fleet roughness map: every vehicle's road segments (arriving over Zenoh) matched to
//! road tiles of about 50 m, aggregated robustly per tile and kept in a store that survives a
//! crash.

pub mod deploy;
pub mod link;
pub mod tiles;
