//! `roadprof-vehicle`: the whole car from its corners. Subscribes to
//! `roadprof/<vehicle>/estimates` and `roadprof/<vehicle>/states` and publishes:
//!
//! - `roadprof/<vehicle>/preview` ([`RearPreview`]): per rear corner and estimate, the road
//!   ahead of the rear wheel (the next 3 m at 5 cm) from its side's front-wheel estimate on the
//!   distance axis (RL from FL, RR from FR; the vehicle's `wheelbase_m`), with when the wheel
//!   reaches each point at the current speed;
//! - `roadprof/<vehicle>/segments` ([`SegmentRecord`]): each corner's road segments
//!   (`[vehicle] segment_m`, 100 m), made once here (the gateway republishes them on Zenoh);
//! - `roadprof/<vehicle>/vehicle` ([`VehicleState`]): per front-left state, the class fused
//!   from the four corners at the front axle's position (`preview::fuse`, as `roadprof replay`
//!   does), sent once every corner has passed that position by `preview::FUSE_LEAD_M` (the
//!   fusion reads that far ahead for corners late at a class change).
//!
//! It also subscribes to `roadprof/<vehicle>/positions` ([`PositionFix`], the acquisition's GNSS
//! fixes at their own rate, taken as the front axle's position): each fix is placed on the
//! front-left odometer at its drive time, and the positions between fixes are interpolated
//! along it (`classify::Track`). Segments carry their midpoint's position (a rear corner's a
//! wheelbase behind the front axle's), vehicle states the front axle's.
//!
//! ```text
//! roadprof-vehicle [--config roadprof.toml] [--vehicle-id ID] [--vehicle V] [--corners N]
//! ```
//!
//! The per-sample work ([`WholeCar`]) is the estimator's `preview::RoadBehind`,
//! `classify::{Odometer, Segmenter}` and `preview::CornerEvidence`, all allocated when a drive
//! starts, none per sample. Losses are `seq` gaps of both inputs, counted in the heartbeat.
//!
//! Exit status: 0 = stopped by SIGINT/SIGTERM; 1 = iceoryx2 failure; 2 = configuration error.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};

use iceoryx2::prelude::*;
use roadprof_estimator::classify::{Odometer, RoadSegment, Segmenter, Track};
use roadprof_estimator::iso8608::gd_at_class_coordinate;
use roadprof_estimator::methods::{ClassifierDesign, ClassifierMethod};
use roadprof_estimator::pipeline::{ClassifierStage, Estimate};
use roadprof_estimator::preview::{CornerEvidence, FUSE_LEAD_M, FUSE_LOOKBACK_M, RoadBehind, fuse};
use roadprof_estimator::vehicle::VehicleConfig;
use roadprof_estimator::{EstimatorError, Result as CoreResult};
use roadprof_proto::{
    CLASS_NONE, Corner, MAX_CORNERS, PREVIEW_DX_M, PREVIEW_POINTS, PositionFix, RearPreview,
    RoadEstimate, RoadState, SegmentRecord, ServiceKind, VehicleState, class_to_wire,
    estimate_flags, heartbeat_state, names, preview_flags, segment_flags, vehicle_flags,
};
use roadprof_service::config::SegmentClasses;
use roadprof_service::ipc::{Ipc, IpcError, attach_heartbeat_tick};
use roadprof_service::seq::SeqTracker;
use roadprof_service::{BootConfig, CommonArgs, Ended, ServiceError, flow_of, log, wire};

/// Below this speed the car stands: a preview point has no arrival time, m/s.
pub const STANDING_MPS: f64 = 0.1;
/// The road behind a front wheel is kept this much longer than the wheelbase, m.
pub const BEHIND_MARGIN_M: f64 = 20.0;
/// A corner's class evidence counts for a position within this distance of it, m (as offline).
pub const FUSE_TOLERANCE_M: f64 = 0.5;
/// Front-axle samples waiting for the rear wheels: beyond this many (a long stop) the oldest is
/// sent without them.
pub const PENDING_MAX: usize = 8192;
/// Class evidence kept per corner, points (the evidence spans the wheelbase, the fusion's
/// read-ahead and look-back, and the margin).
const EVIDENCE_MAX: usize = 16384;
/// Position fixes kept on the odometer: at 10 Hz over six minutes, far more than a segment
/// (its midpoint is looked up once the segment has ended).
pub const TRACK_MAX: usize = 4096;
/// Front-left (t_s, odometer) pairs kept to place a fix: 0.5 s at 1 kHz.
const FRONT_HISTORY: usize = 512;
/// Position fixes waiting for the front-left odometer to reach their time; beyond this many
/// (no estimates coming) the oldest is dropped and counted.
pub const FIXES_WAITING_MAX: usize = 1024;

/// A position fix not yet placed on the odometer, or the end of its drive.
#[derive(Debug, Clone, Copy)]
enum Waiting {
    Fix {
        t_s: f64,
        lat_deg: f64,
        lon_deg: f64,
    },
    EndOfDrive,
}

/// One front-axle sample waiting for the rear wheels to reach its position.
#[derive(Debug, Clone, Copy)]
struct Pending {
    seq: u64,
    source_t_ns: u64,
    t_s: f64,
    v_mps: f64,
    distance_m: f64,
}

/// The whole car's per-sample work, without IPC: previews from estimates, segments and the
/// fused vehicle state from states.
pub struct WholeCar {
    wheelbase_m: f64,
    corners: usize,
    segment_m: f64,
    /// Each corner's odometer over its estimates.
    odometers: [Odometer; MAX_CORNERS],
    /// The road each front wheel estimated, on its odometer (FL, FR).
    behind: [RoadBehind; 2],
    /// Each corner's segmenter (`None` with segments off).
    segmenters: [Option<Segmenter>; MAX_CORNERS],
    /// With smoothed segments: the classifier design each corner's own classifier runs on.
    smoothing: Option<ClassifierDesign>,
    /// With smoothed segments: each corner's classifier on its road estimates, whose
    /// estimates the segmenter summarises (instead of the classifier service's states).
    smoothers: [Option<ClassifierStage>; MAX_CORNERS],
    /// Each corner's class evidence on the road-position (front-axle) axis.
    evidence: [CornerEvidence; MAX_CORNERS],
    /// How far each corner has driven on the road-position axis (rears: odometer − wheelbase).
    reach_m: [f64; MAX_CORNERS],
    /// Index after each corner's last segment sent (the `seq` of its end-of-drive marker).
    next_segment: [u64; MAX_CORNERS],
    pending: VecDeque<Pending>,
    /// The car's position fixes on the front-left odometer.
    track: Track,
    /// Fixes newer than the front-left states so far.
    fixes_waiting: VecDeque<Waiting>,
    /// (t_s, distance_m) of the latest front-left states, to place a fix between the two
    /// around its time (also one that comes a little late).
    front_history: VecDeque<(f64, f64)>,
    /// The front-left drive ended: the next fix starts a new track.
    track_stale: bool,
    /// The front-left drive ended before the fixes' own end-of-drive came: that marker, when
    /// it comes, has nothing left to close.
    fixes_closed_early: bool,
    /// Fixes dropped (too many waiting, or not finite).
    pub fixes_dropped: u64,
}

fn behind_for(wheelbase_m: f64) -> CoreResult<RoadBehind> {
    RoadBehind::new(PREVIEW_DX_M, wheelbase_m + BEHIND_MARGIN_M)
}

fn segmenter_for(segment_m: f64) -> CoreResult<Option<Segmenter>> {
    if segment_m > 0.0 {
        Segmenter::new(segment_m).map(Some)
    } else {
        Ok(None)
    }
}

impl WholeCar {
    /// A car of `corners` corners (2–4) with `wheelbase_m`; segments of `segment_m` (0 = off).
    pub fn new(wheelbase_m: f64, corners: usize, segment_m: f64) -> CoreResult<WholeCar> {
        if !(wheelbase_m.is_finite() && wheelbase_m > 0.0) {
            return Err(EstimatorError::OutOfRange {
                name: "wheelbase_m",
                value: wheelbase_m,
                expected: "> 0 m",
            });
        }
        let seg = segmenter_for(segment_m)?;
        // A front wheel's newest evidence is a wheelbase and the read-ahead beyond the position
        // fused; the fusion looks back from there.
        let span = wheelbase_m + FUSE_LEAD_M + FUSE_LOOKBACK_M + BEHIND_MARGIN_M;
        Ok(WholeCar {
            wheelbase_m,
            corners: corners.clamp(1, MAX_CORNERS),
            segment_m,
            odometers: [Odometer::default(); MAX_CORNERS],
            behind: [behind_for(wheelbase_m)?, behind_for(wheelbase_m)?],
            segmenters: [seg.clone(), seg.clone(), seg.clone(), seg],
            smoothing: None,
            smoothers: Default::default(),
            evidence: std::array::from_fn(|_| CornerEvidence::bounded(span, EVIDENCE_MAX)),
            reach_m: [f64::NEG_INFINITY; MAX_CORNERS],
            next_segment: [0; MAX_CORNERS],
            pending: VecDeque::with_capacity(PENDING_MAX),
            track: Track::bounded(TRACK_MAX),
            fixes_waiting: VecDeque::with_capacity(FIXES_WAITING_MAX),
            front_history: VecDeque::with_capacity(FRONT_HISTORY),
            track_stale: false,
            fixes_closed_early: false,
            fixes_dropped: 0,
        })
    }

    /// Segments from a classifier of the car's own per corner on `design` (e.g. the spatial
    /// classifier with `SpatialClassifierSettings::smoothed`), fed with the corners' road
    /// estimates, instead of from the classifier service's states. Nothing changes with
    /// segments off.
    pub fn with_segment_classifier(mut self, design: ClassifierDesign) -> WholeCar {
        if self.segmenters[0].is_some() {
            self.smoothers =
                std::array::from_fn(|_| Some(ClassifierStage::new(design.classifier())));
            self.smoothing = Some(design);
        }
        self
    }

    /// True when the segments come from the car's own classifier
    /// ([`WholeCar::with_segment_classifier`]).
    pub fn segments_smoothed(&self) -> bool {
        self.smoothing.is_some()
    }

    /// Adds estimate `e` of `corner` to its segments.
    fn segment_estimate(
        &mut self,
        corner: Corner,
        e: &Estimate,
        segment: &mut impl FnMut(SegmentRecord),
    ) {
        let c = corner.index();
        let (track, behind) = (&self.track, self.behind_m(corner));
        let next = &mut self.next_segment[c];
        if let Some(s) = &mut self.segmenters[c] {
            s.push(e, &mut |seg: RoadSegment| {
                send_segment(corner, &seg, track, behind, next, segment)
            });
        }
    }

    /// The end of `corner`'s drive for its segments: what its own classifier still holds, the
    /// last, partial segment, the end-of-drive marker; then both start afresh.
    fn end_segments(&mut self, corner: Corner, segment: &mut impl FnMut(SegmentRecord)) {
        let c = corner.index();
        let (track, behind) = (&self.track, self.behind_m(corner));
        let next = &mut self.next_segment[c];
        if let Some(s) = &mut self.segmenters[c] {
            let mut send =
                |seg: RoadSegment| send_segment(corner, &seg, track, behind, next, segment);
            if let Some(stage) = &mut self.smoothers[c] {
                stage.finish(&mut |e| s.push(&e, &mut send));
            }
            s.finish(&mut send);
            segment(SegmentRecord {
                seq: *next,
                corner: corner as u8,
                flags: segment_flags::END_OF_DRIVE,
                ..SegmentRecord::default()
            });
        }
        self.next_segment[c] = 0;
        if let Ok(s) = segmenter_for(self.segment_m) {
            self.segmenters[c] = s;
        }
        if let Some(design) = &self.smoothing {
            self.smoothers[c] = Some(ClassifierStage::new(design.classifier()));
        }
    }

    /// How far behind the front-left odometer `corner` drives the same road, m.
    fn behind_m(&self, corner: Corner) -> f64 {
        if corner.is_rear() {
            self.wheelbase_m
        } else {
            0.0
        }
    }

    /// A position fix from the acquisition (or the end of its drive): placed on the front-left
    /// odometer once the front-left states have reached its time.
    pub fn on_fix(&mut self, f: &PositionFix) {
        let w = if f.is_end_of_drive() {
            if std::mem::take(&mut self.fixes_closed_early) {
                return;
            }
            Waiting::EndOfDrive
        } else if f.t_s.is_finite()
            && (-90.0..=90.0).contains(&f.lat_deg)
            && (-180.0..=180.0).contains(&f.lon_deg)
        {
            Waiting::Fix {
                t_s: f.t_s,
                lat_deg: f.lat_deg,
                lon_deg: f.lon_deg,
            }
        } else {
            self.fixes_dropped += 1;
            return;
        };
        if self.fixes_waiting.len() >= FIXES_WAITING_MAX {
            self.fixes_waiting.pop_front();
            self.fixes_dropped += 1;
        }
        self.fixes_waiting.push_back(w);
        self.place_fixes();
    }

    /// Places the waiting fixes up to the front-left states' time, each at the odometer
    /// interpolated between the two states around it (a fix older than the history kept
    /// goes to its oldest distance).
    fn place_fixes(&mut self) {
        let Some(&(t1, _)) = self.front_history.back() else {
            return;
        };
        while let Some(Waiting::Fix {
            t_s,
            lat_deg,
            lon_deg,
        }) = self.fixes_waiting.front().copied()
        {
            if t_s > t1 {
                break;
            }
            self.fixes_waiting.pop_front();
            let h = &self.front_history;
            let i = h.partition_point(|p| p.0 < t_s);
            let x = match (i.checked_sub(1).map(|j| h[j]), h.get(i)) {
                (Some((t0, x0)), Some(&(t, x))) if t > t0 => x0 + (x - x0) * (t_s - t0) / (t - t0),
                (_, Some(&(_, x))) => x,
                (Some((_, x0)), None) => x0,
                (None, None) => continue,
            };
            if self.track_stale {
                self.track.clear();
                self.track_stale = false;
            }
            self.track.push(x, lat_deg, lon_deg);
        }
    }

    /// The front-left drive ended: its remaining fixes are placed at its last distance (up to
    /// the position fixes' own end-of-drive), and the next fix starts a new track. (The fixes'
    /// marker is sent after the samples' and normally waits in the queue; when it has not come
    /// yet, every waiting fix is this drive's.)
    fn end_fixes(&mut self) {
        let x = self.front_history.back().map(|(_, x)| *x);
        self.fixes_closed_early = true;
        while let Some(w) = self.fixes_waiting.front().copied() {
            match w {
                Waiting::Fix {
                    lat_deg, lon_deg, ..
                } => {
                    self.fixes_waiting.pop_front();
                    if let Some(x) = x {
                        self.track.push(x, lat_deg, lon_deg);
                    }
                }
                Waiting::EndOfDrive => {
                    self.fixes_waiting.pop_front();
                    self.fixes_closed_early = false;
                    break;
                }
            }
        }
        self.front_history.clear();
        self.track_stale = true;
    }

    /// The car's position (lat, lon) when its front axle was at `distance_m` of the front-left
    /// odometer; `None` without fixes.
    pub fn position_at(&self, distance_m: f64) -> Option<(f64, f64)> {
        self.track.at(distance_m)
    }

    /// An estimate of `corner`: a front corner stores its road, a rear corner gets its preview
    /// (`out`); with smoothed segments ([`WholeCar::with_segment_classifier`]) the corner's
    /// classifier takes it, and the segments it completes go to `segment`. An end-of-drive
    /// marker starts the corner's odometer (and road, and smoothed segments) afresh.
    pub fn on_estimate(
        &mut self,
        corner: Corner,
        e: &RoadEstimate,
        out: &mut impl FnMut(RearPreview),
        segment: &mut impl FnMut(SegmentRecord),
    ) {
        let c = corner.index();
        let side = c % 2;
        if self.segments_smoothed() {
            if e.is_end_of_drive() {
                self.end_segments(corner, segment);
            } else if let Some(est) = self.smoothers[c]
                .as_mut()
                .and_then(|stage| stage.push(&wire::aligned_road(e)))
            {
                self.segment_estimate(corner, &est, segment);
            }
        }
        if e.is_end_of_drive() {
            self.odometers[c] = Odometer::default();
            if corner.is_rear() {
                out(RearPreview {
                    seq: e.seq,
                    source_t_ns: e.source_t_ns,
                    t_s: e.t_s,
                    corner: corner as u8,
                    flags: preview_flags::END_OF_DRIVE,
                    ..RearPreview::default()
                });
            }
            if !corner.is_rear()
                && let Ok(b) = behind_for(self.wheelbase_m)
            {
                self.behind[side] = b;
            }
            return;
        }
        let v_missing = e.flags & estimate_flags::V_MISSING != 0;
        let v = if v_missing { f64::NAN } else { e.v_mps };
        let x = self.odometers[c].advance(e.t_s, v);
        if !corner.is_rear() {
            if e.flags & estimate_flags::VALID != 0 {
                self.behind[side].push(x, e.z_r_hat_m);
            }
            return;
        }
        let mut p = RearPreview {
            seq: e.seq,
            source_t_ns: e.source_t_ns,
            t_s: e.t_s,
            v_mps: if v_missing { 0.0 } else { e.v_mps },
            distance_m: x,
            start_m: (x / PREVIEW_DX_M).ceil() * PREVIEW_DX_M,
            corner: corner as u8,
            ..RearPreview::default()
        };
        let standing = v_missing || !e.v_mps.is_finite() || e.v_mps < STANDING_MPS;
        if v_missing {
            p.flags |= preview_flags::V_MISSING;
        }
        if standing {
            p.flags |= preview_flags::STANDING;
        }
        let behind = &self.behind[side];
        for k in 0..PREVIEW_POINTS {
            let xk = p.start_m + k as f64 * PREVIEW_DX_M;
            if let Some(z) = behind.at(xk - self.wheelbase_m).filter(|z| z.is_finite()) {
                p.z_r_m[k] = z;
                p.valid |= 1 << k;
            }
            if !standing {
                p.eta_s[k] = ((xk - x) / e.v_mps) as f32;
            }
        }
        out(p);
    }

    /// A state of `corner`: its segments (`segment`; unless they are smoothed) and, for the
    /// front-axle samples whose position every corner has now passed, the fused vehicle state
    /// (`vehicle`).
    pub fn on_state(
        &mut self,
        corner: Corner,
        rs: &RoadState,
        segment: &mut impl FnMut(SegmentRecord),
        vehicle: &mut impl FnMut(VehicleState),
    ) {
        let c = corner.index();
        // The fixes go on the front-left states' odometer: the one segments and vehicle states
        // are looked up on. (A fix comes before the samples after it, so when a state is here,
        // every fix up to its time has been published.)
        if corner == Corner::FL {
            if rs.is_end_of_drive() {
                self.end_fixes();
            } else if rs.t_s.is_finite() {
                if self.front_history.len() >= FRONT_HISTORY {
                    self.front_history.pop_front();
                }
                self.front_history.push_back((rs.t_s, rs.distance_m));
                self.place_fixes();
            }
        }
        let live_segments = !self.segments_smoothed();
        if rs.is_end_of_drive() {
            if live_segments {
                self.end_segments(corner, segment);
            }
            if corner == Corner::FL {
                // The last wheelbase is never confirmed: sent with what there is.
                while let Some(p) = self.pending.pop_front() {
                    vehicle(self.fused(&p, false));
                }
                vehicle(VehicleState {
                    seq: rs.seq,
                    source_t_ns: rs.source_t_ns,
                    t_s: rs.t_s,
                    distance_m: rs.distance_m,
                    flags: vehicle_flags::END_OF_DRIVE,
                    ..VehicleState::default()
                });
            }
            self.evidence[c].clear();
            self.reach_m[c] = f64::NEG_INFINITY;
            return;
        }
        if live_segments {
            self.segment_estimate(corner, &wire::estimate(rs), segment);
        }
        let road_x = if corner.is_rear() {
            rs.distance_m - self.wheelbase_m
        } else {
            rs.distance_m
        };
        self.evidence[c].push(road_x, rs.gd_n0_m3);
        self.reach_m[c] = road_x;
        if corner == Corner::FL {
            if self.pending.len() >= PENDING_MAX
                && let Some(p) = self.pending.pop_front()
            {
                vehicle(self.fused(&p, false));
            }
            self.pending.push_back(Pending {
                seq: rs.seq,
                source_t_ns: rs.source_t_ns,
                t_s: rs.t_s,
                v_mps: rs.v_mps,
                distance_m: rs.distance_m,
            });
        }
        // A front-axle position is complete once every corner is `FUSE_LEAD_M` past it: the
        // fusion reads that far ahead (the same answer as offline, where all is known).
        let passed = self.reach_m[..self.corners]
            .iter()
            .fold(f64::INFINITY, |m, r| m.min(*r));
        while let Some(p) = self.pending.front().copied() {
            if p.distance_m + FUSE_LEAD_M > passed {
                break;
            }
            self.pending.pop_front();
            vehicle(self.fused(&p, true));
        }
    }

    /// The vehicle state of front-axle sample `p` from the evidence there.
    fn fused(&self, p: &Pending, confirmed: bool) -> VehicleState {
        let mut s = VehicleState {
            seq: p.seq,
            source_t_ns: p.source_t_ns,
            t_s: p.t_s,
            v_mps: p.v_mps,
            distance_m: p.distance_m,
            ..VehicleState::default()
        };
        if confirmed && self.corners == MAX_CORNERS {
            s.flags |= vehicle_flags::REAR_CONFIRMED;
        }
        if let Some((lat, lon)) = self.track.at(p.distance_m) {
            (s.lat_deg, s.lon_deg) = (lat, lon);
            s.flags |= vehicle_flags::POSITION;
        }
        if let Some(f) = fuse(
            &self.evidence[..self.corners],
            p.distance_m,
            FUSE_TOLERANCE_M,
            FUSE_LEAD_M,
        ) {
            s.class = class_to_wire(Some(wire::wire_class(f.class)));
            s.gd_n0_m3 = gd_at_class_coordinate(f.coordinate);
            s.corners = f.corners as u8;
            s.flags |= vehicle_flags::CLASS;
        } else {
            s.class = CLASS_NONE;
        }
        s
    }
}

/// Sends `seg` of `corner` with its midpoint's and ends' positions on `track` (a rear corner
/// drives `behind_m` behind the front-left odometer the track is on), and notes the index
/// after it in `next`.
fn send_segment(
    corner: Corner,
    seg: &RoadSegment,
    track: &Track,
    behind_m: f64,
    next: &mut u64,
    segment: &mut impl FnMut(SegmentRecord),
) {
    *next = seg.index + 1;
    let place = wire::SegmentPlace {
        mid: track.at(0.5 * (seg.start_m + seg.end_m) - behind_m),
        start: track.at(seg.start_m - behind_m),
        end: track.at(seg.end_m - behind_m),
    };
    segment(wire::segment_record(corner, seg, place));
}

/// The design of the car's own segment classifier that `config` asks for: the spatial
/// classifier with `SpatialClassifierSettings::smoothed` on the pipeline's method settings,
/// after its observer (`[vehicle] segment_classes = "smoothed"` and the spatial classifier in
/// the pipeline; `None` otherwise: the segments then summarise the classifier service's
/// states).
pub fn segment_classifier(
    config: &BootConfig,
    vehicle: &VehicleConfig,
) -> Result<Option<ClassifierDesign>, ServiceError> {
    if config.vehicle.segment_classes != SegmentClasses::Smoothed
        || config.classifier_method()? != ClassifierMethod::Spatial
    {
        return Ok(None);
    }
    let settings = config.method_settings()?.smoothed();
    settings.validate().map_err(method_error)?;
    let store = config.design_store();
    let design = ClassifierDesign::after_observer(
        ClassifierMethod::Spatial,
        config.observer_method()?,
        vehicle,
        &settings,
        store
            .as_ref()
            .map(|s| s as &dyn roadprof_estimator::observe::SolutionStore),
    )
    .map_err(method_error)?;
    Ok(Some(design))
}

/// A method error of the vehicle service (its segment classifier's design, its car).
fn method_error(source: EstimatorError) -> ServiceError {
    ServiceError::Method {
        stage: ServiceKind::Vehicle.name(),
        source,
    }
}

/// Runs the vehicle service on the pipeline of `config` until SIGINT/SIGTERM or `stop`.
pub fn run(config: &BootConfig, stop: Option<&AtomicBool>) -> Result<Ended, ServiceError> {
    let vehicle = config.vehicle()?;
    let corners = config.pipeline.corners;
    let mut car = WholeCar::new(vehicle.wheelbase_m, corners, config.vehicle.segment_m)
        .map_err(method_error)?;
    let segments_from = if config.vehicle.segment_m <= 0.0 {
        "off"
    } else if let Some(design) = segment_classifier(config, &vehicle)? {
        car = car.with_segment_classifier(design);
        "smoothed classes of the road estimates"
    } else {
        "the classifier service's live classes"
    };
    let vid = &config.pipeline.vehicle_id;
    let ipc = Ipc::new(&config.iceoryx2, vid, ServiceKind::Vehicle.name())?;
    let flow = flow_of(config);
    // Outputs and heartbeat first: downstream may already be waiting.
    let mut previews = ipc.publisher::<RearPreview>(&names::preview(vid), flow)?;
    let mut segments = ipc.publisher::<SegmentRecord>(&names::segments(vid), flow)?;
    let mut states_out = ipc.publisher::<VehicleState>(&names::vehicle(vid), flow)?;
    let mut heartbeat = ipc.heartbeat_publisher(ServiceKind::Vehicle, corners)?;
    let estimates = ipc.subscriber::<RoadEstimate>(&names::estimates(vid))?;
    let states = ipc.subscriber::<RoadState>(&names::states(vid))?;
    let fixes = ipc.subscriber::<PositionFix>(&names::positions(vid))?;
    let waitset = ipc.waitset()?;
    let g_estimates = estimates.attach(&waitset, "estimates")?;
    let g_states = states.attach(&waitset, "states")?;
    let g_fixes = fixes.attach(&waitset, "positions")?;
    let tick = attach_heartbeat_tick(&waitset)?;
    heartbeat.publish()?;
    log::info(&format!(
        "ready: {} + {} + {} -> {}, {}, {} ({corners} corners, wheelbase {} m, segments {} m: {segments_from})",
        names::estimates(vid),
        names::states(vid),
        names::positions(vid),
        names::preview(vid),
        names::segments(vid),
        names::vehicle(vid),
        vehicle.wheelbase_m,
        config.vehicle.segment_m
    ));

    let mut fixes_reported = 0u64;
    let mut seen_estimates = SeqTracker::default();
    let mut seen_states = SeqTracker::default();
    let mut failure: Option<IpcError> = None;
    let mut requested = false;
    let result = loop {
        let r = waitset.wait_and_process(|id| {
            let ticked = id.has_event_from(&tick);
            let beat = &mut heartbeat.beat;
            if id.has_event_from(&g_fixes) || ticked {
                let drained = fixes.drain(|f| car.on_fix(f));
                if let Err(e) = drained {
                    log::warn(&format!("positions: {e}"));
                }
            }
            if id.has_event_from(&g_estimates) || ticked {
                let drained = estimates.drain(|e| {
                    let Ok(corner) = Corner::try_from(e.corner) else {
                        return;
                    };
                    let c = corner.index();
                    seen_estimates.observe(c, e.seq);
                    beat.received[c] += 1;
                    if e.flags & estimate_flags::VALID == 0 && !e.is_end_of_drive() {
                        beat.invalid[c] += 1;
                    }
                    let (mut sent_previews, mut sent_segments) = (0, 0);
                    car.on_estimate(
                        corner,
                        e,
                        &mut |p| {
                            if previews.send(p).is_ok() {
                                sent_previews += 1;
                            }
                        },
                        &mut |s| {
                            if segments.send(s).is_ok() {
                                sent_segments += 1;
                            }
                        },
                    );
                    beat.published[c] += sent_previews + sent_segments;
                });
                if let Err(e) = drained {
                    log::warn(&format!("estimates: {e}"));
                }
                for p in [previews.flush(), segments.flush()] {
                    if let Err(e) = p {
                        log::warn(&format!("output: {e}"));
                    }
                }
            }
            if id.has_event_from(&g_states) || ticked {
                let drained = states.drain(|rs| {
                    let Ok(corner) = Corner::try_from(rs.corner) else {
                        return;
                    };
                    let c = corner.index();
                    if corner == Corner::FL {
                        // The fixes up to this state's time were published before it was made:
                        // take them now, even in the middle of a long drain of the states.
                        let _ = fixes.receive_each(|f| car.on_fix(f));
                    }
                    seen_states.observe(c, rs.seq);
                    beat.received[c] += 1;
                    let (mut sent_segments, mut sent_states) = (0, 0);
                    car.on_state(
                        corner,
                        rs,
                        &mut |s| {
                            if segments.send(s).is_ok() {
                                sent_segments += 1;
                            }
                        },
                        &mut |v| {
                            if states_out.send(v).is_ok() {
                                sent_states += 1;
                            }
                        },
                    );
                    beat.published[c] += sent_segments;
                    beat.published[Corner::FL.index()] += sent_states;
                });
                if let Err(e) = drained {
                    log::warn(&format!("states: {e}"));
                }
                for p in [segments.flush(), states_out.flush()] {
                    if let Err(e) = p {
                        log::warn(&format!("output: {e}"));
                    }
                }
            }
            for (lost, (a, b)) in beat
                .lost
                .iter_mut()
                .zip(seen_estimates.lost.iter().zip(&seen_states.lost))
            {
                *lost = a + b;
            }
            if ticked {
                if car.fixes_dropped > fixes_reported {
                    log::warn(&format!(
                        "positions: {} fixes dropped (out of range, or no front-left states came to place them)",
                        car.fixes_dropped - fixes_reported
                    ));
                    fixes_reported = car.fixes_dropped;
                }
                beat.publish_errors = previews.errors() + segments.errors() + states_out.errors();
                if let Err(e) = heartbeat.publish() {
                    failure.get_or_insert(e);
                    return CallbackProgression::Stop;
                }
                if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
                    requested = true;
                    return CallbackProgression::Stop;
                }
            }
            CallbackProgression::Continue
        });
        match r {
            // A wait interrupted by a signal that is not a termination request is no reason
            // to stop.
            Err(_) if !ipc.stop_requested() => continue,
            other => break other,
        }
    };
    heartbeat.beat.state = heartbeat_state::STOPPING;
    let _ = heartbeat.publish();
    if let Some(e) = failure {
        return Err(e.into());
    }
    match result {
        Ok(_) if requested => Ok(Ended::Stopped),
        Ok(_) => Ok(Ended::Stopped),
        Err(e) => Err(IpcError::new("wait", e).into()),
    }
}

/// Options of the vehicle service.
#[derive(clap::Parser, Debug)]
#[command(version)]
pub struct VehicleArgs {
    /// Options every service accepts.
    #[command(flatten)]
    pub common: CommonArgs,
    /// Length of the road segments, m (0 = off); `[vehicle] segment_m`.
    #[arg(long)]
    pub segment_m: Option<f64>,
    /// What the segments summarise: `smoothed` (the car's own classifier deciding as a map can,
    /// up to half a minute later) or `live` (the classifier service's states);
    /// `[vehicle] segment_classes`.
    #[arg(long)]
    pub segment_classes: Option<SegmentClasses>,
}

impl VehicleArgs {
    /// The boot configuration with every override of these options, validated.
    pub fn load(&self) -> Result<BootConfig, ServiceError> {
        let mut c = BootConfig::load(self.common.config.as_deref())?;
        self.common.apply(&mut c);
        if let Some(m) = self.segment_m {
            c.vehicle.segment_m = m;
        }
        if let Some(k) = self.segment_classes {
            c.vehicle.segment_classes = k;
        }
        c.validate()?;
        Ok(c)
    }
}

/// Entry point of the `roadprof-vehicle` binary (and of `roadprof service vehicle`): parses
/// `argv` (program name first) and runs; returns the exit status.
pub fn cli_main<I: IntoIterator<Item = String>>(argv: I) -> i32 {
    roadprof_service::service_main::<VehicleArgs, _>(
        "roadprof-vehicle",
        Some("roadprof vehicle service: rear-axle preview, road segments, fused vehicle state"),
        argv,
        |a: &VehicleArgs| a.load(),
        |config| run(&config, None),
    )
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const L: f64 = 2.7;
    const DT: f64 = 0.005;

    fn road(x: f64) -> f64 {
        0.01 * (x / 2.0).sin() + 0.003 * (x * 3.1).cos()
    }

    fn estimate(corner: Corner, k: u64, v: f64) -> RoadEstimate {
        let x = v * k as f64 * DT;
        let z = if corner.is_rear() {
            road(x - L)
        } else {
            road(x)
        };
        RoadEstimate {
            seq: k,
            t_s: k as f64 * DT,
            v_mps: v,
            z_r_hat_m: z,
            corner: corner as u8,
            flags: estimate_flags::VALID,
            ..RoadEstimate::default()
        }
    }

    #[test]
    fn the_rear_preview_is_the_front_road_a_wheelbase_later_with_arrival_times() {
        let mut car = WholeCar::new(L, 4, 0.0).unwrap();
        let v = 14.0;
        let mut last = None;
        for k in 0..2000 {
            for corner in Corner::ALL {
                car.on_estimate(
                    corner,
                    &estimate(corner, k, v),
                    &mut |p| {
                        if corner == Corner::RL {
                            last = Some(p);
                        }
                    },
                    &mut |_| {},
                );
            }
        }
        let p = last.unwrap();
        assert_eq!(p.seq, 1999);
        assert!(p.start_m >= p.distance_m && p.start_m - p.distance_m < PREVIEW_DX_M);
        // The front wheel is a wheelbase ahead: the whole 3 m are known up to its reach.
        let known = (0..PREVIEW_POINTS).filter(|k| p.at(*k).is_some()).count();
        assert!(known >= 53, "{known} of {PREVIEW_POINTS}: {:x}", p.valid);
        for k in 0..known {
            let x = p.start_m + k as f64 * PREVIEW_DX_M;
            // Rear odometer x is the road the front drove at x - L.
            let truth = road(x - L);
            assert!((p.at(k).unwrap() - truth).abs() < 2e-4, "{k}");
            let eta = (x - p.distance_m) / v;
            assert!((f64::from(p.eta_s[k]) - eta).abs() < 1e-5);
        }
        assert_eq!(p.flags & preview_flags::STANDING, 0);
        // Standing: no arrival times, flagged.
        let mut standing = None;
        let mut e = estimate(Corner::RL, 2000, v);
        e.v_mps = 0.0;
        car.on_estimate(Corner::RL, &e, &mut |p| standing = Some(p), &mut |_| {});
        let s = standing.unwrap();
        assert_ne!(s.flags & preview_flags::STANDING, 0);
        assert!(s.eta_s.iter().all(|t| *t == 0.0));
        // Nothing non-finite ever goes out.
        assert!(s.z_r_m.iter().chain(&p.z_r_m).all(|z| z.is_finite()));
    }

    #[test]
    fn the_vehicle_state_waits_for_the_rear_wheels_and_fuses_all_four() {
        let mut car = WholeCar::new(L, 4, 100.0).unwrap();
        let v = 10.0;
        let mut out = Vec::new();
        let mut segs = Vec::new();
        let n = 4000u64; // 200 m
        let gd = [2.56e-4, 1.024e-3, 1.024e-3, 1.024e-3]; // C, D, D, D: D
        for k in 0..n {
            for corner in Corner::ALL {
                let rs = RoadState {
                    seq: k,
                    t_s: k as f64 * DT,
                    v_mps: v,
                    distance_m: v * k as f64 * DT,
                    gd_n0_m3: gd[corner.index()] * 1.1,
                    class: 2,
                    corner: corner as u8,
                    flags: estimate_flags::VALID,
                    ..RoadState::default()
                };
                car.on_state(corner, &rs, &mut |s| segs.push(s), &mut |s| out.push(s));
            }
        }
        // Released once every corner is the fusion's read-ahead past: all but the last
        // wheelbase and read-ahead (174 samples).
        let behind = ((L + FUSE_LEAD_M) / (v * DT)).ceil() as usize;
        assert!(
            out.len() + behind + 1 >= n as usize && out.len() < n as usize,
            "{}",
            out.len()
        );
        assert!(out.iter().enumerate().all(|(i, s)| s.seq == i as u64));
        let s = out[2000];
        assert_eq!(s.corners, 0b1111);
        assert_ne!(s.flags & vehicle_flags::REAR_CONFIRMED, 0);
        assert_eq!(s.class, 3, "{s:?}");
        // The coordinate of the three that voted D (the fourth, C, is outvoted).
        assert!((s.gd_n0_m3 / (1.024e-3 * 1.1) - 1.0).abs() < 1e-9, "{s:?}");
        // The front axle's end sends the rest unconfirmed, then the marker.
        let end = RoadState {
            seq: n,
            corner: 0,
            flags: estimate_flags::END_OF_DRIVE,
            ..RoadState::default()
        };
        car.on_state(Corner::FL, &end, &mut |s| segs.push(s), &mut |s| {
            out.push(s)
        });
        assert_eq!(out.len(), n as usize + 1);
        assert!(out[n as usize].is_end_of_drive());
        assert_eq!(out[n as usize - 1].flags & vehicle_flags::REAR_CONFIRMED, 0);
        // 100 m segments: 0-100 per corner so far (the second waits for its IRI), the end of
        // FL's drive gives its last, then its end-of-drive marker.
        let fl: Vec<&SegmentRecord> = segs.iter().filter(|s| s.corner == 0).collect();
        assert_eq!(fl.len(), 3, "{segs:?}");
        assert_eq!((fl[0].seq, fl[1].seq, fl[2].seq), (0, 1, 2));
        assert!(fl[2].is_end_of_drive() && !fl[1].is_end_of_drive());
        assert!(
            segs.iter()
                .all(|s| s.gd_n0_m3.is_finite() && s.iri_m_per_km.is_finite())
        );
    }

    /// Straight north at `v`: the latitude of odometer `x`.
    fn lat_of(x: f64) -> f64 {
        45.0 + x / 111_195.0
    }

    #[test]
    fn fixes_are_placed_on_the_odometer_and_give_segments_and_states_their_position() {
        let mut car = WholeCar::new(L, 4, 100.0).unwrap();
        let v = 12.5;
        let (mut segs, mut out) = (Vec::new(), Vec::new());
        let n = 2000u64; // 250 m
        for k in 0..n {
            let t = k as f64 * DT;
            // 10 Hz fixes, sent (as live) before the samples' estimates reach the service.
            if k.is_multiple_of(20) {
                car.on_fix(&PositionFix {
                    seq: k / 20,
                    t_s: t,
                    lat_deg: lat_of(v * t),
                    lon_deg: 5.0,
                    ..PositionFix::default()
                });
            }
            for corner in Corner::ALL {
                car.on_estimate(corner, &estimate(corner, k, v), &mut |_| {}, &mut |_| {});
            }
            for corner in Corner::ALL {
                let rs = RoadState {
                    seq: k,
                    t_s: t,
                    v_mps: v,
                    distance_m: v * t,
                    gd_n0_m3: 2.56e-4,
                    class: 2,
                    corner: corner as u8,
                    flags: estimate_flags::VALID,
                    ..RoadState::default()
                };
                car.on_state(corner, &rs, &mut |s| segs.push(s), &mut |s| out.push(s));
            }
        }
        // The front axle's position at every state, to a millimetre of latitude.
        assert!(out.len() > 1800, "{}", out.len());
        for s in &out {
            assert_ne!(s.flags & vehicle_flags::POSITION, 0);
            let err_m = (s.lat_deg - lat_of(s.distance_m)).abs() * 111_195.0;
            assert!(err_m < 1e-3, "{err_m} m at {}", s.distance_m);
        }
        // Segment midpoints: the front's at 50 m, the rear's a wheelbase behind.
        let first = |c: Corner| *segs.iter().find(|s| s.corner == c as u8).unwrap();
        for (c, behind) in [(Corner::FL, 0.0), (Corner::RR, L)] {
            let s = first(c);
            assert_ne!(s.flags & segment_flags::POSITION, 0);
            let mid = 0.5 * (s.start_m + s.end_m);
            let err_m = (s.lat_deg - lat_of(mid - behind)).abs() * 111_195.0;
            assert!(err_m < 1e-3, "{c:?}: {err_m} m");
            // And its ends (what a map spreads the segment over).
            assert_ne!(s.flags & segment_flags::ENDS, 0);
            for (lat, at) in [(s.start_lat_deg, s.start_m), (s.end_lat_deg, s.end_m)] {
                // Before the first fix (a rear wheel's first metres) the track holds its start.
                let err_m = (lat - lat_of((at - behind).max(0.0))).abs() * 111_195.0;
                assert!(err_m < 1e-3, "{c:?} end: {err_m} m");
            }
        }
        // Out-of-range fixes are dropped and counted, never placed.
        car.on_fix(&PositionFix {
            t_s: 1.0,
            lat_deg: 95.0,
            ..PositionFix::default()
        });
        assert_eq!(car.fixes_dropped, 1);
        // The end of the drive, then a new drive: its fixes start a new track.
        let state = |flags: u8, t_s: f64| RoadState {
            seq: n,
            t_s,
            corner: Corner::FL as u8,
            flags,
            ..RoadState::default()
        };
        car.on_fix(&PositionFix {
            flags: roadprof_proto::position_flags::END_OF_DRIVE,
            ..PositionFix::default()
        });
        car.on_fix(&PositionFix {
            t_s: 0.0,
            lat_deg: 10.0,
            lon_deg: 20.0,
            ..PositionFix::default()
        });
        let (mut segs, mut out) = (Vec::new(), Vec::new());
        car.on_state(
            Corner::FL,
            &state(estimate_flags::END_OF_DRIVE, 0.0),
            &mut |s| segs.push(s),
            &mut |s| out.push(s),
        );
        assert!((car.position_at(0.0).unwrap().0 - 45.0).abs() < 1e-9);
        car.on_state(
            Corner::FL,
            &state(estimate_flags::VALID, 0.0),
            &mut |s| segs.push(s),
            &mut |s| out.push(s),
        );
        assert_eq!(car.position_at(0.0), Some((10.0, 20.0)));
        assert_eq!(car.position_at(1e6), Some((10.0, 20.0)));
    }

    #[test]
    fn a_late_fix_is_placed_where_the_car_was_at_its_time() {
        let mut car = WholeCar::new(L, 4, 0.0).unwrap();
        let v = 20.0;
        for k in 0..200u64 {
            let t = k as f64 * DT;
            let rs = RoadState {
                seq: k,
                t_s: t,
                v_mps: v,
                distance_m: v * t,
                corner: Corner::FL as u8,
                flags: estimate_flags::VALID,
                ..RoadState::default()
            };
            car.on_state(Corner::FL, &rs, &mut |_| {}, &mut |_| {});
        }
        // Fixes of 0.2025 s and 0.5 s come after the states have passed them.
        for t in [0.2025, 0.5] {
            car.on_fix(&PositionFix {
                t_s: t,
                lat_deg: lat_of(v * t),
                lon_deg: 5.0,
                ..PositionFix::default()
            });
        }
        for x in [v * 0.2025, v * 0.3, v * 0.5] {
            let err_m = (car.position_at(x).unwrap().0 - lat_of(x)).abs() * 111_195.0;
            assert!(err_m < 1e-3, "{err_m} m at {x} m");
        }
    }

    #[test]
    fn the_live_vehicle_class_is_the_offline_one() {
        use roadprof_estimator::preview::fused_class;
        // B up to 100 m of road, then D; the corners see the change 0, 3, 8 and 12 m late.
        let late = [0.0, 3.0, 8.0, 12.0];
        let gd = |c: usize, road_x: f64| {
            if road_x >= 100.0 + late[c] {
                1.024e-3
            } else {
                6.4e-5
            }
        };
        let mut car = WholeCar::new(L, 4, 0.0).unwrap();
        let mut offline: [CornerEvidence; 4] = Default::default();
        let v = 12.0;
        let mut out = Vec::new();
        for k in 0..4000u64 {
            for corner in Corner::ALL {
                let distance_m = v * k as f64 * DT;
                let road_x = distance_m - if corner.is_rear() { L } else { 0.0 };
                let rs = RoadState {
                    seq: k,
                    t_s: k as f64 * DT,
                    v_mps: v,
                    distance_m,
                    gd_n0_m3: gd(corner.index(), road_x),
                    corner: corner as u8,
                    flags: estimate_flags::VALID,
                    ..RoadState::default()
                };
                offline[corner.index()].push(road_x, rs.gd_n0_m3);
                car.on_state(corner, &rs, &mut |_| {}, &mut |s| out.push(s));
            }
        }
        let confirmed: Vec<&VehicleState> = out
            .iter()
            .filter(|s| s.flags & vehicle_flags::REAR_CONFIRMED != 0)
            .collect();
        assert!(confirmed.len() > 3000, "{}", confirmed.len());
        let mut switched = None;
        for s in confirmed {
            let want = fused_class(&offline, s.distance_m, FUSE_TOLERANCE_M)
                .map(|c| class_to_wire(Some(wire::wire_class(c))));
            assert_eq!(Some(s.class), want, "at {} m", s.distance_m);
            if s.class == 3 && switched.is_none() {
                switched = Some(s.distance_m);
            }
        }
        // The vehicle changes with the first corner, not the latest.
        let at = switched.unwrap();
        assert!((100.0..100.1).contains(&at), "{at}");
    }

    #[test]
    fn smoothed_segments_summarise_the_road_estimates_not_the_live_states() {
        use roadprof_estimator::iso8608::IsoClass;
        use roadprof_estimator::methods::MethodSettings;
        use roadprof_estimator::sim::{RoadPiece, RoadSpec};
        use roadprof_estimator::vehicle::VehicleConfig;
        // 360 m of class D road at 15 m/s (front corners only, on their true road), while the
        // classifier service's states claim class A throughout.
        let vehicle = VehicleConfig::preset("sedan").unwrap();
        let settings = MethodSettings::default().smoothed();
        let design = ClassifierDesign::new(ClassifierMethod::Spatial, &vehicle, &settings).unwrap();
        let road = RoadSpec::new(7, vec![RoadPiece::iso(IsoClass::D, 400.0)])
            .build()
            .unwrap();
        let mut car = WholeCar::new(L, 2, 100.0)
            .unwrap()
            .with_segment_classifier(design);
        assert!(car.segments_smoothed());
        let (v, dt) = (15.0, 1.0 / vehicle.sample_rate_hz);
        let n = (360.0 / (v * dt)) as u64;
        let mut segs = Vec::new();
        for k in 0..n {
            let t = k as f64 * dt;
            for corner in [Corner::FL, Corner::FR] {
                let e = RoadEstimate {
                    seq: k,
                    t_s: t,
                    v_mps: v,
                    z_r_hat_m: road.height_at(v * t + 0.3 * corner.index() as f64),
                    corner: corner as u8,
                    flags: estimate_flags::VALID,
                    ..RoadEstimate::default()
                };
                car.on_estimate(corner, &e, &mut |_| {}, &mut |s| segs.push(s));
                let rs = RoadState {
                    seq: k,
                    t_s: t,
                    v_mps: v,
                    distance_m: v * t,
                    gd_n0_m3: 1.0e-6,
                    class: 0,
                    corner: corner as u8,
                    flags: estimate_flags::VALID,
                    ..RoadState::default()
                };
                car.on_state(corner, &rs, &mut |s| segs.push(s), &mut |_| {});
            }
        }
        // Half a minute of look-ahead: at 15 m/s nothing is decided before the drive ends.
        assert!(segs.is_empty(), "{segs:?}");
        for corner in [Corner::FL, Corner::FR] {
            let end = RoadEstimate {
                seq: n,
                t_s: n as f64 * dt,
                ..RoadEstimate::end_of_drive(corner, n as f64 * dt, 0)
            };
            car.on_estimate(corner, &end, &mut |_| {}, &mut |s| segs.push(s));
            let end_state = RoadState {
                seq: n,
                corner: corner as u8,
                flags: estimate_flags::END_OF_DRIVE,
                ..RoadState::default()
            };
            car.on_state(corner, &end_state, &mut |s| segs.push(s), &mut |_| {});
        }
        for corner in [Corner::FL, Corner::FR] {
            let mine: Vec<&SegmentRecord> =
                segs.iter().filter(|s| s.corner == corner as u8).collect();
            // 0-100, 100-200, 200-300, 300-360, then the end-of-drive marker, once.
            assert_eq!(mine.len(), 5, "{corner:?}: {mine:?}");
            assert!(
                mine[..4]
                    .iter()
                    .enumerate()
                    .all(|(i, s)| s.seq == i as u64 && !s.is_end_of_drive() && s.class == 3)
            );
            assert!(mine[4].is_end_of_drive() && mine[4].seq == 4);
        }
        // The next drive starts afresh: its first segment is index 0 again.
        let e = RoadEstimate {
            t_s: 0.0,
            v_mps: v,
            corner: 0,
            flags: estimate_flags::VALID,
            ..RoadEstimate::default()
        };
        segs.clear();
        car.on_estimate(Corner::FL, &e, &mut |_| {}, &mut |s| segs.push(s));
        let end = RoadEstimate::end_of_drive(Corner::FL, 0.0, 0);
        car.on_estimate(Corner::FL, &end, &mut |_| {}, &mut |s| segs.push(s));
        assert_eq!(segs.len(), 1, "{segs:?}");
        assert!(segs[0].is_end_of_drive() && segs[0].seq == 0);
    }

    #[test]
    fn the_segment_classifier_is_the_smoothed_spatial_one_or_none() {
        use roadprof_estimator::classify::SMOOTHED_LOOKAHEAD_S;
        let mut config = BootConfig::default();
        config.pipeline.design_cache = "off".into();
        let vehicle = config.vehicle().unwrap();
        let design = segment_classifier(&config, &vehicle).unwrap().unwrap();
        // Half a minute of look-ahead: the smoothed settings, not the live ones.
        let lag_s =
            ClassifierStage::new(design.classifier()).lag_samples() as f64 / vehicle.sample_rate_hz;
        assert!(lag_s >= SMOOTHED_LOOKAHEAD_S - 1.0, "{lag_s} s");
        config.vehicle.segment_classes = SegmentClasses::Live;
        assert!(segment_classifier(&config, &vehicle).unwrap().is_none());
        config.vehicle.segment_classes = SegmentClasses::Smoothed;
        config.pipeline.classifier = "paper".into();
        assert!(segment_classifier(&config, &vehicle).unwrap().is_none());
        assert_eq!("live".parse(), Ok(SegmentClasses::Live));
        assert!(
            "smooth"
                .parse::<SegmentClasses>()
                .unwrap_err()
                .contains("`smoothed` or `live`")
        );
    }

    #[test]
    fn bad_wheelbases_are_refused() {
        assert!(WholeCar::new(0.0, 4, 0.0).is_err());
        assert!(WholeCar::new(f64::NAN, 4, 0.0).is_err());
        assert!(WholeCar::new(2.7, 4, 5.0).is_err());
    }
}
