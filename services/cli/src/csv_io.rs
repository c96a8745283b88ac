//! The drive-CSV reader and estimate-CSV writer live in `roadprof-service` (shared with the
//! acquisition service and `roadprof tap`, so there is one copy); re-exported here.

pub use roadprof_service::csv_io::*;
