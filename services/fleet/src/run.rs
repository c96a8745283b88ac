//! Running a fleet over Zenoh in real time: each vehicle with its own client session (as its
//! gateway would have), a liveliness token on `roadprof/<id>/gateway`, and one publisher per
//! corner on `roadprof/<id>/<corner>/segment` (congestion control *block*, as the gateway
//! publishes segments).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use roadprof_proto::Corner;
use roadprof_proto::zenoh::{encode_segment, liveliness_key, segment_key, unix_now_ns};
use tokio::sync::Semaphore;
use tokio::task::JoinSet;
use zenoh::Session;
use zenoh::qos::CongestionControl;

use crate::FleetError;
use crate::network::Network;
use crate::vehicle::Vehicle;

/// Sessions opened at the same time while the fleet starts.
pub const OPEN_CONCURRENCY: usize = 32;

/// What fleet to run.
#[derive(Debug, Clone, PartialEq)]
pub struct FleetOptions {
    /// Number of vehicles.
    pub vehicles: usize,
    /// How long they drive (wall clock, from when every session is open).
    pub duration: Duration,
    /// Seed of the vehicles' starts, speeds, turns and errors (the network has its own).
    pub seed: u64,
    /// Vehicle ids are `<prefix><k:04>`, k = 1..=vehicles.
    pub id_prefix: String,
    /// Zenoh sessions; `None` = one per vehicle (the default). Fewer are shared round-robin.
    pub sessions: Option<usize>,
    /// Simulation step, wall clock.
    pub tick: Duration,
}

impl Default for FleetOptions {
    fn default() -> FleetOptions {
        FleetOptions {
            vehicles: 10,
            duration: Duration::from_secs(60),
            seed: 1,
            id_prefix: String::from("v"),
            sessions: None,
            tick: Duration::from_millis(250),
        }
    }
}

impl FleetOptions {
    /// Id of vehicle `k` (1-based).
    pub fn vehicle_id(&self, k: usize) -> String {
        format!("{}{k:04}", self.id_prefix)
    }

    /// Every vehicle id, in order.
    pub fn vehicle_ids(&self) -> Vec<String> {
        (1..=self.vehicles).map(|k| self.vehicle_id(k)).collect()
    }
}

/// What one vehicle published.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleReport {
    /// Vehicle id.
    pub id: String,
    /// Segments completed (each four messages).
    pub segments: u64,
    /// Messages published.
    pub published: u64,
    /// Publications Zenoh refused.
    pub failed: u64,
    /// Distance driven, m.
    pub odometer_m: f64,
}

/// What the fleet did.
#[derive(Debug, Clone, PartialEq)]
pub struct FleetReport {
    /// Per vehicle, in id order.
    pub vehicles: Vec<VehicleReport>,
    /// Zenoh sessions opened.
    pub sessions: usize,
    /// Time to open every session and declare every publisher, s.
    pub open_s: f64,
    /// Time driven, s.
    pub drive_s: f64,
}

impl FleetReport {
    /// Messages published by the whole fleet.
    pub fn published(&self) -> u64 {
        self.vehicles.iter().map(|v| v.published).sum()
    }

    /// Segments completed by the whole fleet.
    pub fn segments(&self) -> u64 {
        self.vehicles.iter().map(|v| v.segments).sum()
    }

    /// Publications refused, whole fleet.
    pub fn failed(&self) -> u64 {
        self.vehicles.iter().map(|v| v.failed).sum()
    }
}

/// Counters shared with a progress printer.
#[derive(Debug, Default)]
pub struct Progress {
    /// Messages published so far.
    pub published: AtomicU64,
    /// Publications refused so far.
    pub failed: AtomicU64,
}

/// Runs the fleet: opens the sessions (`config(k, id)` gives the configuration of session `k`,
/// the id being its first vehicle's), then drives every vehicle for `options.duration` in real
/// time, publishing its segments as they complete.
pub async fn run_fleet<F>(
    network: Arc<Network>,
    options: &FleetOptions,
    config: F,
    progress: Arc<Progress>,
) -> Result<FleetReport, FleetError>
where
    F: Fn(usize, &str) -> Result<zenoh::Config, FleetError>,
{
    if options.vehicles == 0 {
        return Err(FleetError::Options("--vehicles must be at least 1".into()));
    }
    let n_sessions = options
        .sessions
        .unwrap_or(options.vehicles)
        .clamp(1, options.vehicles);
    let ids = options.vehicle_ids();
    let opened = Instant::now();
    let limit = Arc::new(Semaphore::new(OPEN_CONCURRENCY));
    let mut opening = JoinSet::new();
    for (k, id) in ids.iter().take(n_sessions).enumerate() {
        let id = id.clone();
        let cfg = config(k, &id)?;
        let limit = limit.clone();
        opening.spawn(async move {
            let _permit = limit.acquire_owned().await;
            let s = zenoh::open(cfg).await;
            (k, id, s)
        });
    }
    let mut sessions: Vec<Option<Session>> = vec![None; n_sessions];
    let mut first_error = None;
    while let Some(done) = opening.join_next().await {
        match done {
            Ok((k, _, Ok(s))) => sessions[k] = Some(s),
            Ok((_, id, Err(e))) => {
                first_error.get_or_insert(FleetError::Zenoh(format!("session of {id}: {e}")));
            }
            Err(e) => {
                first_error.get_or_insert(FleetError::Zenoh(format!("opening a session: {e}")));
            }
        }
    }
    let sessions: Vec<Session> = sessions.into_iter().flatten().collect();
    if let Some(e) = first_error {
        for s in sessions {
            let _ = s.close().await;
        }
        return Err(e);
    }
    // Publishers and liveliness tokens, vehicle by vehicle.
    let mut vehicles = Vec::with_capacity(options.vehicles);
    for (k, id) in ids.iter().enumerate() {
        let session = &sessions[k % n_sessions];
        let token = session
            .liveliness()
            .declare_token(liveliness_key(id))
            .await
            .map_err(|e| FleetError::Zenoh(format!("liveliness token of {id}: {e}")))?;
        let mut pubs = Vec::with_capacity(4);
        for corner in Corner::ALL {
            let key = segment_key(id, corner);
            let p = session
                .declare_publisher(key.clone())
                .congestion_control(CongestionControl::Block)
                .await
                .map_err(|e| FleetError::Zenoh(format!("publisher {key}: {e}")))?;
            pubs.push(p);
        }
        let v = Vehicle::new(id, &network, options.seed, k as u64);
        vehicles.push((v, pubs, token));
    }
    let open_s = opened.elapsed().as_secs_f64();
    let start = tokio::time::Instant::now();
    let end = start + options.duration;
    let tick = options.tick.max(Duration::from_millis(10));
    let mut driving = JoinSet::new();
    for (k, (mut v, pubs, token)) in vehicles.into_iter().enumerate() {
        let network = network.clone();
        let progress = progress.clone();
        driving.spawn(async move {
            // Spread the vehicles' ticks over one tick so they do not all wake together.
            let phase = tick.mul_f64((k % 97) as f64 / 97.0);
            let mut next = start + phase;
            let mut last = start;
            let (mut published, mut failed) = (0u64, 0u64);
            loop {
                let now = next.min(end);
                tokio::time::sleep_until(now).await;
                let dt = now.duration_since(last).as_secs_f64();
                last = now;
                for mut m in v.advance(&network, dt) {
                    m.stamp_ns = unix_now_ns();
                    let p = &pubs[m.corner.index()];
                    match p.put(encode_segment(&m)).await {
                        Ok(()) => {
                            published += 1;
                            progress.published.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(_) => {
                            failed += 1;
                            progress.failed.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
                if now >= end {
                    break;
                }
                next += tick;
            }
            drop(token);
            (
                k,
                VehicleReport {
                    id: v.id().to_string(),
                    segments: v.segments(),
                    published,
                    failed,
                    odometer_m: v.odometer_m(),
                },
            )
        });
    }
    let mut reports: Vec<Option<VehicleReport>> = vec![None; options.vehicles];
    while let Some(done) = driving.join_next().await {
        let (k, r) = done.map_err(|e| FleetError::Zenoh(format!("a vehicle task: {e}")))?;
        reports[k] = Some(r);
    }
    let drive_s = start.elapsed().as_secs_f64();
    for s in sessions {
        s.close()
            .await
            .map_err(|e| FleetError::Zenoh(format!("closing a session: {e}")))?;
    }
    Ok(FleetReport {
        vehicles: reports.into_iter().flatten().collect(),
        sessions: n_sessions,
        open_s,
        drive_s,
    })
}
