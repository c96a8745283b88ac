//! The running map: segments in over Zenoh, checked and turned into tile reports on Zenoh's
//! thread, committed in batches by one writer thread, and the committed tiles served (HTTP in
//! [`crate::http`], the Zenoh queryable here).
//!
//! Nothing is counted before it is committed: `segments`, `reports` and each tile's values are
//! what the store holds. A bad message is counted by its reason and logged (the first ten of a
//! reason, then every thousandth), and the map goes on.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::{Registry, Unit};
use roadprof_proto::zenoh::unix_now_ns;
use zenoh::Wait;
use zenoh::key_expr::KeyExpr;

use crate::aggregate::{DropReason, Region, TileState, reports_of};
use crate::config::MapConfig;
use crate::store::{Pending, Store};
use crate::tiles::Tile;

/// Segments accepted but not yet committed, at most (beyond it a segment is dropped as
/// `backlog`: the store cannot keep up).
pub const QUEUE_CAPACITY: usize = 65_536;

/// Segments committed in one transaction, at most.
pub const MAX_BATCH: usize = 4_096;

/// Publish → map delays kept for the stats' quantiles.
pub const DELAY_WINDOW: usize = 10_000;

/// `reason` label of dropped segments.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct ReasonLabel {
    reason: &'static str,
}

/// Counters and the tiles, shared by the Zenoh callbacks, the writer and the HTTP side.
pub struct Shared {
    /// The settings.
    pub config: MapConfig,
    region: Region,
    owned: KeyExpr<'static>,
    /// Committed tiles.
    tiles: RwLock<HashMap<Tile, TileState>>,
    registry: Registry,
    segments: Counter,
    reports: Counter,
    dropped: Family<ReasonLabel, Counter>,
    not_mine: Counter,
    tiles_gauge: Gauge,
    delay: Histogram,
    commit: Histogram,
    queries: Counter,
    store_errors: Counter,
    delays: Mutex<VecDeque<f64>>,
    last_commit_ok: AtomicBool,
    started: Instant,
    last_commit_ms: AtomicU64,
}

/// Milliseconds since the Unix epoch now.
pub fn unix_ms() -> u64 {
    unix_now_ns() / 1_000_000
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl Shared {
    /// The shared state over the tiles a store held.
    pub fn new(config: MapConfig, tiles: HashMap<Tile, TileState>, segments: u64) -> Result<Self> {
        config.validate()?;
        let region = config.region()?;
        let owned = KeyExpr::try_from(config.tiles.clone())
            .map_err(|e| anyhow::anyhow!("map.tiles = {}: {e}", config.tiles))?
            .into_owned();
        let mut registry = Registry::with_prefix("roadprof_map");
        let s = Shared {
            config,
            region,
            owned,
            tiles: RwLock::new(HashMap::new()),
            registry: Registry::default(),
            segments: Counter::default(),
            reports: Counter::default(),
            dropped: Family::default(),
            not_mine: Counter::default(),
            tiles_gauge: Gauge::default(),
            delay: Histogram::new(exponential_buckets(1e-4, 2.0, 18)),
            commit: Histogram::new(exponential_buckets(1e-4, 2.0, 16)),
            queries: Counter::default(),
            store_errors: Counter::default(),
            delays: Mutex::new(VecDeque::with_capacity(DELAY_WINDOW)),
            last_commit_ok: AtomicBool::new(true),
            started: Instant::now(),
            last_commit_ms: AtomicU64::new(0),
        };
        let counters = [
            ("segments", "Segments committed to the store", &s.segments),
            (
                "reports",
                "Tile reports committed (a segment reports on every tile it crossed)",
                &s.reports,
            ),
            (
                "not_mine",
                "Segments whose tiles all lie outside this instance's --tiles",
                &s.not_mine,
            ),
            ("queries", "Zenoh tile queries answered", &s.queries),
            (
                "store_errors",
                "Batches the store failed to write",
                &s.store_errors,
            ),
        ];
        for (name, help, counter) in counters {
            registry.register(name, help, counter.clone());
        }
        registry.register("dropped", "Segments dropped, by reason", s.dropped.clone());
        registry.register("tiles", "Tiles on the map", s.tiles_gauge.clone());
        let timings = [
            (
                "delay",
                "Publish (sender's stamp) to arrival at the map",
                &s.delay,
            ),
            ("commit", "Time to commit one batch durably", &s.commit),
        ];
        for (name, help, histogram) in timings {
            registry.register_with_unit(name, help, Unit::Seconds, histogram.clone());
        }
        for reason in DropReason::LABELS.into_iter().chain(["backlog"]) {
            let _ = s.dropped.get_or_create(&ReasonLabel { reason });
        }
        s.segments.inc_by(segments);
        let reports: u64 = tiles.values().map(|t| t.reports).sum();
        s.reports.inc_by(reports);
        s.tiles_gauge.set(tiles.len() as i64);
        let s = Shared {
            registry,
            tiles: RwLock::new(tiles),
            ..s
        };
        Ok(s)
    }

    /// The OpenMetrics text of `/metrics`.
    pub fn render_metrics(&self) -> String {
        let mut out = String::new();
        if prometheus_client::encoding::text::encode(&mut out, &self.registry).is_err() {
            out.clear();
        }
        out
    }

    /// Runs `f` over the committed tiles.
    pub fn with_tiles<R>(&self, f: impl FnOnce(&HashMap<Tile, TileState>) -> R) -> R {
        let guard = self
            .tiles
            .read()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        f(&guard)
    }

    /// True when `tile` is one this instance keeps.
    pub fn owns(&self, tile: Tile) -> bool {
        KeyExpr::try_from(tile.key()).is_ok_and(|k| self.owned.intersects(&k))
    }

    /// Counts a dropped segment under `reason` and logs it (the first ten of a reason, then
    /// every thousandth: a flood of bad messages does not flood the log).
    fn drop_segment(&self, key: &str, reason: &'static str, why: &dyn std::fmt::Display) {
        let n = self.dropped.get_or_create(&ReasonLabel { reason }).inc() + 1;
        if n <= 10 || n.is_multiple_of(1000) {
            tracing::warn!(%key, count = n, "dropped a segment: {why}");
        }
    }

    /// Checks one received segment; the accepted one is returned for the writer.
    pub fn receive(&self, key: &str, payload: &[u8]) -> Option<Pending> {
        let (m, mut reports) =
            match reports_of(key, payload, self.config.max_message_bytes, &self.region) {
                Ok(r) => r,
                Err(reason) => {
                    self.drop_segment(key, reason.label(), &reason);
                    return None;
                }
            };
        reports.retain(|(t, _)| self.owns(*t));
        if reports.is_empty() {
            self.not_mine.inc();
            return None;
        }
        let now_ns = unix_now_ns();
        if m.stamp_ns > 0 && now_ns >= m.stamp_ns {
            let d = (now_ns - m.stamp_ns) as f64 * 1e-9;
            self.delay.observe(d);
            let mut delays = lock(&self.delays);
            if delays.len() >= DELAY_WINDOW {
                delays.pop_front();
            }
            delays.push_back(d);
        }
        Some(Pending {
            vehicle: m.vehicle,
            at_ms: now_ns / 1_000_000,
            reports,
        })
    }

    fn on_committed(&self, changed: HashMap<Tile, TileState>, segments: u64, took: Duration) {
        let mut reports = 0;
        {
            let mut tiles = self
                .tiles
                .write()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            for (tile, state) in changed {
                let before = tiles.get(&tile).map_or(0, |t| t.reports);
                reports += state.reports - before;
                tiles.insert(tile, state);
            }
            self.tiles_gauge.set(tiles.len() as i64);
        }
        self.segments.inc_by(segments);
        self.reports.inc_by(reports);
        self.commit.observe(took.as_secs_f64());
        self.last_commit_ok.store(true, Ordering::Relaxed);
        self.last_commit_ms.store(unix_ms(), Ordering::Relaxed);
    }

    /// The JSON of `GET /api/v1/stats`.
    pub fn stats(&self) -> serde_json::Value {
        let mut delays: Vec<f64> = lock(&self.delays).iter().copied().collect();
        delays.sort_by(f64::total_cmp);
        let q = |p: f64| -> Option<f64> {
            (!delays.is_empty()).then(|| {
                let i = ((delays.len() - 1) as f64 * p).round() as usize;
                delays[i.min(delays.len() - 1)] * 1e3
            })
        };
        let dropped: BTreeMap<&'static str, u64> = DropReason::LABELS
            .into_iter()
            .chain(["backlog"])
            .map(|reason| {
                (
                    reason,
                    self.dropped.get_or_create(&ReasonLabel { reason }).get(),
                )
            })
            .collect();
        serde_json::json!({
            "segments": self.segments.get(),
            "reports": self.reports.get(),
            "tiles": self.with_tiles(|t| t.len()),
            "dropped": dropped,
            "not_mine": self.not_mine.get(),
            "store_errors": self.store_errors.get(),
            "queries": self.queries.get(),
            "delay_ms": { "count": delays.len(), "p50": q(0.5), "p99": q(0.99) },
            "uptime_s": self.started.elapsed().as_secs_f64(),
        })
    }

    /// True while the store's last write succeeded.
    pub fn store_ok(&self) -> bool {
        self.last_commit_ok.load(Ordering::Relaxed)
    }

    /// Last successful commit, ms since the Unix epoch (0: none since start).
    pub fn last_commit_ms(&self) -> u64 {
        self.last_commit_ms.load(Ordering::Relaxed)
    }

    /// Counts a Zenoh query answered.
    pub fn count_query(&self) {
        self.queries.inc();
    }
}

/// The writer: takes accepted segments off the queue and commits them in batches (at most
/// [`MAX_BATCH`], waiting at most `batch_ms` for more), until the queue's senders are gone.
fn write_loop(shared: &Shared, store: &Store, rx: &Receiver<Pending>) {
    let batch_wait = Duration::from_millis(shared.config.batch_ms);
    loop {
        let first = match rx.recv_timeout(Duration::from_millis(200)) {
            Ok(p) => p,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => return,
        };
        let mut batch = vec![first];
        let until = Instant::now() + batch_wait;
        while batch.len() < MAX_BATCH {
            let left = until.saturating_duration_since(Instant::now());
            match rx.recv_timeout(left) {
                Ok(p) => batch.push(p),
                Err(_) => break,
            }
        }
        let started = Instant::now();
        let result = shared.with_tiles(|tiles| store.apply(&batch, tiles, shared.config.window));
        let result = match result {
            Ok(c) => Ok(c),
            Err(first_error) => {
                // One retry: a transient I/O error should not cost the batch.
                tracing::warn!("{first_error}; retrying once");
                std::thread::sleep(Duration::from_millis(100));
                shared.with_tiles(|tiles| store.apply(&batch, tiles, shared.config.window))
            }
        };
        match result {
            Ok(changed) => shared.on_committed(changed, batch.len() as u64, started.elapsed()),
            Err(e) => {
                shared.store_errors.inc();
                shared.last_commit_ok.store(false, Ordering::Relaxed);
                tracing::error!("{e}: {} segments not stored (not counted)", batch.len());
            }
        }
    }
}

/// The map's Zenoh side and writer, running.
pub struct Running {
    session: zenoh::Session,
    tx: Option<SyncSender<Pending>>,
    writer: Option<std::thread::JoinHandle<()>>,
    subscriber: Option<zenoh::pubsub::Subscriber<()>>,
    queryable: Option<zenoh::query::Queryable<()>>,
}

/// Opens the Zenoh session, subscribes to every vehicle's segments, declares the queryable on
/// the owned tiles and starts the writer.
pub fn start(shared: Arc<Shared>, store: Store, zenoh_config: zenoh::Config) -> Result<Running> {
    let session = zenoh::open(zenoh_config)
        .wait()
        .map_err(|e| anyhow::anyhow!("zenoh session: {e}"))?;
    let (tx, rx) = std::sync::mpsc::sync_channel::<Pending>(QUEUE_CAPACITY);
    let writer = {
        let shared = shared.clone();
        std::thread::Builder::new()
            .name("map-writer".into())
            .spawn(move || write_loop(&shared, &store, &rx))
            .context("starting the writer thread")?
    };
    let subscriber = {
        let shared = shared.clone();
        let tx = tx.clone();
        session
            .declare_subscriber(roadprof_proto::zenoh::ALL_SEGMENTS_KEY)
            .callback(move |sample| {
                let key = sample.key_expr().as_str();
                let payload = sample.payload().to_bytes();
                if let Some(p) = shared.receive(key, &payload) {
                    match tx.try_send(p) {
                        Ok(()) => {}
                        Err(TrySendError::Full(_)) => {
                            shared.drop_segment(key, "backlog", &"the store's queue is full");
                        }
                        Err(TrySendError::Disconnected(_)) => {}
                    }
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh subscriber: {e}"))?
    };
    let queryable = {
        let owned = shared.owned.clone();
        let tiles = shared.config.tiles.clone();
        session
            .declare_queryable(owned)
            .callback(move |query| answer(&shared, &query))
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh queryable on {tiles}: {e}"))?
    };
    Ok(Running {
        session,
        tx: Some(tx),
        writer: Some(writer),
        subscriber: Some(subscriber),
        queryable: Some(queryable),
    })
}

/// Answers a tile query: every owned tile whose key the query's key expression intersects
/// (and inside its `bbox=lon1,lat1,lon2,lat2` parameter when given).
fn answer(shared: &Shared, query: &zenoh::query::Query) {
    shared.count_query();
    let bbox = query.parameters().get("bbox").map(Region::parse);
    let bbox = match bbox {
        Some(Err(e)) => {
            let _ = query.reply_err(format!("bbox: {e}")).wait();
            return;
        }
        Some(Ok(r)) => Some(r),
        None => None,
    };
    let wanted = query.key_expr().clone();
    let replies: Vec<(String, String)> = shared.with_tiles(|tiles| {
        tiles
            .iter()
            .filter(|(t, _)| {
                let (lat, lon) = t.centre();
                bbox.is_none_or(|b| b.contains(lat, lon))
            })
            .filter_map(|(t, s)| {
                let key = t.key();
                let k = KeyExpr::try_from(key.as_str()).ok()?;
                (wanted.intersects(&k) && shared.owned.intersects(&k)).then(|| {
                    (
                        key.clone(),
                        roadprof_proto::zenoh::encode_tile(&s.message(*t)),
                    )
                })
            })
            .collect()
    });
    for (key, json) in replies {
        if let Err(e) = query.reply(key, json).wait() {
            tracing::warn!("tile query reply: {e}");
            return;
        }
    }
}

impl Running {
    /// Stops receiving, lets the writer commit what it holds, closes the session.
    pub fn stop(mut self) -> Result<()> {
        if let Some(s) = self.subscriber.take() {
            let _ = s.undeclare().wait();
        }
        if let Some(q) = self.queryable.take() {
            let _ = q.undeclare().wait();
        }
        self.tx.take();
        if let Some(w) = self.writer.take() {
            w.join()
                .map_err(|_| anyhow::anyhow!("the writer thread panicked"))?;
        }
        self.session
            .close()
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh close: {e}"))
    }
}
