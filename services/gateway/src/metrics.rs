//! Prometheus metrics, via prometheus-client (OpenMetrics text on `GET /metrics`).
//!
//! The services only count (cumulative counters in their heartbeats, latest values in their
//! messages); the gateway turns that into metrics. A heartbeat's counters are cumulative since
//! the service started: the gateway adds the increase to its own counters, and after a restart
//! (a counter went down) the new value, so the exported counters never go backwards across a
//! service restart. Labels are bounded: `service` (3 values) and `corner` (4).

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::{Registry, Unit};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::model::{Corner, CornerState, Counters, ServiceKind};

/// `service` label.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct ServiceLabel {
    /// Service name.
    pub service: &'static str,
}

/// `corner` label.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct CornerLabel {
    /// Corner name.
    pub corner: &'static str,
}

/// `kind` label of the gateway's own publications.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct KindLabel {
    /// `state` or `road`.
    pub kind: &'static str,
}

type FGauge = Gauge<f64, AtomicU64>;

/// Every metric the gateway exports.
#[derive(Debug)]
pub struct Metrics {
    registry: Registry,
    samples: Family<ServiceLabel, Counter>,
    invalid: Family<ServiceLabel, Counter>,
    dropped: Family<ServiceLabel, Counter>,
    observer_resets: Family<CornerLabel, Counter>,
    service_up: Family<ServiceLabel, Gauge>,
    heartbeat_age: Family<ServiceLabel, FGauge>,
    states: Family<CornerLabel, Counter>,
    class: Family<CornerLabel, Gauge>,
    gd: Family<CornerLabel, FGauge>,
    speed: Family<CornerLabel, FGauge>,
    sprung_mass: Family<CornerLabel, FGauge>,
    unsprung_mass: Family<CornerLabel, FGauge>,
    tyre_stiffness: Family<CornerLabel, FGauge>,
    body_accel_bias: Family<CornerLabel, FGauge>,
    adaptation_resets: Family<CornerLabel, Counter>,
    /// Last cumulative adaptation-reset count seen per corner ([`Corner::index`]).
    last_adaptation_resets: [AtomicU64; 4],
    wheel_refits: Family<CornerLabel, Counter>,
    last_wheel_refits: [AtomicU64; 4],
    wheel_refit_resets: Family<CornerLabel, Counter>,
    last_wheel_refit_resets: [AtomicU64; 4],
    moving_stops: Family<CornerLabel, Counter>,
    last_moving_stops: [AtomicU64; 4],
    latency: Histogram,
    vehicle_class: Gauge,
    vehicle_gd: FGauge,
    publications: Family<KindLabel, Counter>,
    publish_drops: Counter,
    last_counters: [Counters; ServiceKind::ALL.len()],
}

/// Buckets of the end-to-end latency, s: 10 µs … ≈ 5 s, ×2.
fn latency_buckets() -> impl Iterator<Item = f64> {
    exponential_buckets(10e-6, 2.0, 20)
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    /// Registers every metric under the `roadprof` prefix.
    pub fn new() -> Metrics {
        let mut registry = Registry::with_prefix("roadprof");
        let m = Metrics {
            samples: Family::default(),
            invalid: Family::default(),
            dropped: Family::default(),
            observer_resets: Family::default(),
            service_up: Family::default(),
            heartbeat_age: Family::default(),
            states: Family::default(),
            class: Family::default(),
            gd: Family::default(),
            speed: Family::default(),
            sprung_mass: Family::default(),
            unsprung_mass: Family::default(),
            tyre_stiffness: Family::default(),
            body_accel_bias: Family::default(),
            adaptation_resets: Family::default(),
            last_adaptation_resets: Default::default(),
            wheel_refits: Family::default(),
            last_wheel_refits: Default::default(),
            wheel_refit_resets: Family::default(),
            last_wheel_refit_resets: Default::default(),
            moving_stops: Family::default(),
            last_moving_stops: Default::default(),
            latency: Histogram::new(latency_buckets()),
            vehicle_class: Gauge::default(),
            vehicle_gd: FGauge::default(),
            publications: Family::default(),
            publish_drops: Counter::default(),
            last_counters: Default::default(),
            registry: Registry::default(),
        };
        registry.register(
            "samples",
            "Samples processed, per service",
            m.samples.clone(),
        );
        registry.register(
            "invalid_samples",
            "Invalid samples (NaN/inf/out of range, treated as missing observations), per service",
            m.invalid.clone(),
        );
        registry.register(
            "dropped",
            "Messages lost upstream (sequence gaps) or dropped by a full buffer, per service",
            m.dropped.clone(),
        );
        registry.register(
            "observer_resets",
            "Times the observer's road estimate of a corner stopped being valid (a reset after a detected divergence, or a gap in its input)",
            m.observer_resets.clone(),
        );
        registry.register(
            "service_up",
            "1 while the service's heartbeat is fresh, else 0",
            m.service_up.clone(),
        );
        registry.register_with_unit(
            "heartbeat_age",
            "Age of the service's last heartbeat (NaN before the first)",
            Unit::Seconds,
            m.heartbeat_age.clone(),
        );
        registry.register(
            "states",
            "Road states received from the classifier, per corner",
            m.states.clone(),
        );
        registry.register(
            "class",
            "ISO 8608 road class per corner: 1 = A ... 8 = H, 0 = no decision",
            m.class.clone(),
        );
        registry.register(
            "gd_n0_cubic_meters",
            "Displacement PSD Gd(n0) at n0 = 0.1 cycles/m per corner, m^3 (NaN when unknown)",
            m.gd.clone(),
        );
        registry.register(
            "speed_meters_per_second",
            "Vehicle speed seen by each corner, m/s",
            m.speed.clone(),
        );
        registry.register(
            "sprung_mass_kg",
            "Sprung mass the observer's model uses per corner (online-adapted), kg (NaN when the observer has none)",
            m.sprung_mass.clone(),
        );
        registry.register(
            "unsprung_mass_kg",
            "Unsprung mass the observer's model uses per corner (the online wheel refit once one took over), kg (NaN when the observer has none)",
            m.unsprung_mass.clone(),
        );
        registry.register(
            "tyre_stiffness_newtons_per_meter",
            "Tyre stiffness the observer's model uses per corner (the online wheel refit once one took over), N/m (NaN when the observer has none)",
            m.tyre_stiffness.clone(),
        );
        registry.register(
            "body_accelerometer_bias_meters_per_second_squared",
            "The body accelerometer's bias the observer reads off the stops and takes off the channel, per corner, m/s² (0 while none is clear; NaN when the observer has no physical model)",
            m.body_accel_bias.clone(),
        );
        registry.register(
            "mass_adaptation_resets",
            "Times the observer's sprung-mass adaptation diverged and was reset to the calibrated value, per corner",
            m.adaptation_resets.clone(),
        );
        registry.register(
            "wheel_refits",
            "Online re-identifications of the wheel (unsprung mass, tyre stiffness) that took over in the observer, per corner",
            m.wheel_refits.clone(),
        );
        registry.register(
            "wheel_refit_resets",
            "Times a refit wheel was followed by an observer reset and the calibrated wheel restored, per corner",
            m.wheel_refit_resets.clone(),
        );
        registry.register(
            "moving_stops",
            "Stops left out of the body accelerometer's bias because the car moved there (the speed read standing while the wheel saw a road: look at the speed sensor), per corner",
            m.moving_stops.clone(),
        );
        registry.register_with_unit(
            "end_to_end_latency",
            "Time from acquisition publishing a sample to the gateway receiving its road state",
            Unit::Seconds,
            m.latency.clone(),
        );
        m.vehicle_gd.set(f64::NAN);
        registry.register(
            "vehicle_class",
            "ISO 8608 class fused from the corners at the front axle: 1 = A ... 8 = H, 0 = no decision",
            m.vehicle_class.clone(),
        );
        registry.register(
            "vehicle_gd_n0_cubic_meters",
            "Fused Gd(n0) at the front axle, m^3 (NaN when unknown)",
            m.vehicle_gd.clone(),
        );
        registry.register(
            "gateway_publications",
            "Zenoh publications of the gateway, per kind",
            m.publications.clone(),
        );
        registry.register(
            "gateway_publish_drops",
            "Publications dropped because the Zenoh side lagged",
            m.publish_drops.clone(),
        );
        Metrics { registry, ..m }
    }

    /// Records the vehicle service's fused state.
    pub fn on_vehicle(&self, v: &roadprof_proto::VehicleState) {
        let decided = v.flags & roadprof_proto::vehicle_flags::CLASS != 0;
        let class = v.class().filter(|_| decided);
        self.vehicle_class
            .set(class.map_or(0, |c| c.index() as i64 + 1));
        self.vehicle_gd.set(if decided && v.gd_n0_m3.is_finite() {
            v.gd_n0_m3
        } else {
            f64::NAN
        });
    }

    /// Records a road state from the classifier; `latency_s` when its origin time is known.
    pub fn on_state(&self, s: &CornerState, latency_s: Option<f64>) {
        let label = CornerLabel {
            corner: s.corner.name(),
        };
        self.states.get_or_create(&label).inc();
        self.class
            .get_or_create(&label)
            .set(s.class.map_or(0, |c| c.index() as i64 + 1));
        self.gd
            .get_or_create(&label)
            .set(if s.gd_n0_m3.is_finite() {
                s.gd_n0_m3
            } else {
                f64::NAN
            });
        self.speed.get_or_create(&label).set(s.speed_mps);
        for (family, v) in [
            (&self.sprung_mass, s.m_s_kg),
            (&self.unsprung_mass, s.m_us_kg),
            (&self.tyre_stiffness, s.k_t_n_per_m),
            (&self.body_accel_bias, s.body_accel_bias_mps2),
        ] {
            family
                .get_or_create(&label)
                .set(if v.is_finite() { v } else { f64::NAN });
        }
        // Cumulative in the states: add the increase (the new value after an observer restart).
        let corner = s.corner.index() % 4;
        for (now, last, family) in [
            (
                s.adaptation_resets,
                &self.last_adaptation_resets[corner],
                &self.adaptation_resets,
            ),
            (
                s.wheel_refits,
                &self.last_wheel_refits[corner],
                &self.wheel_refits,
            ),
            (
                s.wheel_refit_resets,
                &self.last_wheel_refit_resets[corner],
                &self.wheel_refit_resets,
            ),
            (
                s.moving_stops,
                &self.last_moving_stops[corner],
                &self.moving_stops,
            ),
        ] {
            let now = u64::from(now);
            let before = last.swap(now, Ordering::Relaxed);
            let grow = if now >= before { now - before } else { now };
            family.get_or_create(&label).inc_by(grow);
        }
        if let Some(l) = latency_s.filter(|l| l.is_finite() && *l >= 0.0) {
            self.latency.observe(l);
        }
    }

    /// Records a service's cumulative counters from its heartbeat.
    pub fn on_counters(&mut self, service: ServiceKind, now: Counters) {
        let last = std::mem::replace(&mut self.last_counters[service as usize], now);
        let grow = |new: u64, old: u64| if new >= old { new - old } else { new };
        let label = ServiceLabel {
            service: service.name(),
        };
        self.samples
            .get_or_create(&label)
            .inc_by(grow(now.samples, last.samples));
        self.invalid
            .get_or_create(&label)
            .inc_by(grow(now.invalid, last.invalid));
        self.dropped
            .get_or_create(&label)
            .inc_by(grow(now.dropped, last.dropped));
    }

    /// Counts an observer reset of `corner`.
    pub fn on_observer_reset(&self, corner: Corner) {
        self.observer_resets
            .get_or_create(&CornerLabel {
                corner: corner.name(),
            })
            .inc();
    }

    /// Sets a service's liveness gauges (called when rendering).
    pub fn set_service(&self, service: ServiceKind, up: bool, age_s: Option<f64>) {
        let label = ServiceLabel {
            service: service.name(),
        };
        self.service_up.get_or_create(&label).set(i64::from(up));
        self.heartbeat_age
            .get_or_create(&label)
            .set(age_s.unwrap_or(f64::NAN));
    }

    /// Counts a publication.
    pub fn on_publication(&self, kind: &'static str) {
        self.publications.get_or_create(&KindLabel { kind }).inc();
    }

    /// Counts a publication dropped before Zenoh.
    pub fn on_publish_drop(&self) {
        self.publish_drops.inc();
    }

    /// Every corner seen so far has its per-corner series; make the four exist from the start so
    /// dashboards and alerts see 0 rather than nothing.
    pub fn touch_corners(&self, corners: &[Corner]) {
        for c in corners {
            let label = CornerLabel { corner: c.name() };
            let _ = self.states.get_or_create(&label);
            let _ = self.class.get_or_create(&label);
            let _ = self.observer_resets.get_or_create(&label);
            let _ = self.adaptation_resets.get_or_create(&label);
            let _ = self.wheel_refits.get_or_create(&label);
            let _ = self.wheel_refit_resets.get_or_create(&label);
            let _ = self.moving_stops.get_or_create(&label);
        }
        for kind in ["state", "road"] {
            let _ = self.publications.get_or_create(&KindLabel { kind });
        }
    }

    /// The OpenMetrics text.
    pub fn render(&self) -> String {
        let mut out = String::with_capacity(8 * 1024);
        // Writing into a String does not fail.
        let _ = prometheus_client::encoding::text::encode(&mut out, &self.registry);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use roadprof_estimator::iso8608::IsoClass;

    /// The value of the series whose line starts with `prefix` (name and labels).
    fn value(text: &str, prefix: &str) -> f64 {
        text.lines()
            .find_map(|l| l.strip_prefix(prefix).map(|v| v.trim().parse::<f64>()))
            .unwrap_or_else(|| panic!("no {prefix} in\n{text}"))
            .unwrap()
    }

    fn state(corner: Corner, class: Option<IsoClass>, gd: f64) -> CornerState {
        CornerState {
            corner,
            seq: 1,
            t_s: 0.0,
            distance_m: 0.0,
            speed_mps: 12.5,
            class,
            gd_n0_m3: gd,
            freq_hz: 1.0,
            amplitude_m: 0.01,
            confidence: 1.0,
            waviness: 2.0,
            event: None,
            status: crate::model::Status::Ok,
            t_ns: 0,
            source_t_ns: 0,
            m_s_kg: 400.0,
            m_us_kg: 40.0,
            k_t_n_per_m: 200_000.0,
            body_accel_bias_mps2: -0.05,
            adaptation_resets: 0,
            wheel_refits: 0,
            wheel_refit_resets: 0,
            moving_stops: 0,
        }
    }

    #[test]
    fn counters_add_increases_and_survive_restarts() {
        let mut m = Metrics::new();
        let c = |samples, invalid, dropped| Counters {
            samples,
            invalid,
            dropped,
        };
        m.on_counters(ServiceKind::Observer, c(100, 2, 1));
        m.on_counters(ServiceKind::Observer, c(250, 3, 1));
        // Restart: the counters start again from 0; 40 new samples.
        m.on_counters(ServiceKind::Observer, c(40, 0, 0));
        m.on_counters(ServiceKind::Acquisition, c(7, 7, 7));
        m.on_observer_reset(Corner::RL);
        let t = m.render();
        assert_eq!(
            value(&t, r#"roadprof_samples_total{service="observer"}"#),
            290.0
        );
        assert_eq!(
            value(&t, r#"roadprof_invalid_samples_total{service="observer"}"#),
            3.0
        );
        assert_eq!(
            value(&t, r#"roadprof_dropped_total{service="acquisition"}"#),
            7.0
        );
        assert_eq!(
            value(&t, r#"roadprof_observer_resets_total{corner="RL"}"#),
            1.0
        );
    }

    #[test]
    fn the_vehicle_class_is_exported() {
        let m = Metrics::new();
        assert_eq!(value(&m.render(), "roadprof_vehicle_class"), 0.0);
        assert!(value(&m.render(), "roadprof_vehicle_gd_n0_cubic_meters").is_nan());
        let v = roadprof_proto::VehicleState {
            class: 3,
            gd_n0_m3: 1e-3,
            flags: roadprof_proto::vehicle_flags::CLASS,
            ..roadprof_proto::VehicleState::default()
        };
        m.on_vehicle(&v);
        let t = m.render();
        assert_eq!(value(&t, "roadprof_vehicle_class"), 4.0);
        assert_eq!(value(&t, "roadprof_vehicle_gd_n0_cubic_meters"), 1e-3);
    }

    #[test]
    fn per_corner_values_and_latency() {
        let m = Metrics::new();
        m.touch_corners(&Corner::ALL);
        m.on_state(&state(Corner::FL, Some(IsoClass::C), 3e-4), Some(0.002));
        m.on_state(&state(Corner::RR, None, f64::NAN), Some(f64::NAN));
        let reset = |n| CornerState {
            adaptation_resets: n,
            wheel_refits: 2 * n,
            wheel_refit_resets: n,
            moving_stops: n,
            m_s_kg: f64::NAN,
            m_us_kg: f64::NAN,
            k_t_n_per_m: f64::NAN,
            body_accel_bias_mps2: f64::NAN,
            ..state(Corner::FR, None, f64::NAN)
        };
        m.on_state(&reset(2), None);
        m.on_state(&reset(3), None);
        // Observer restarted: its count starts again.
        m.on_state(&reset(1), None);
        m.set_service(ServiceKind::Classifier, true, Some(0.25));
        m.set_service(ServiceKind::Observer, false, None);
        let t = m.render();
        assert_eq!(value(&t, r#"roadprof_class{corner="FL"}"#), 3.0);
        assert_eq!(value(&t, r#"roadprof_class{corner="RR"}"#), 0.0);
        assert_eq!(value(&t, r#"roadprof_class{corner="FR"}"#), 0.0);
        assert_eq!(
            value(&t, r#"roadprof_gd_n0_cubic_meters{corner="FL"}"#),
            3e-4
        );
        assert!(value(&t, r#"roadprof_gd_n0_cubic_meters{corner="RR"}"#).is_nan());
        assert_eq!(value(&t, r#"roadprof_states_total{corner="FL"}"#), 1.0);
        assert_eq!(value(&t, r#"roadprof_sprung_mass_kg{corner="FL"}"#), 400.0);
        assert!(value(&t, r#"roadprof_sprung_mass_kg{corner="FR"}"#).is_nan());
        assert_eq!(value(&t, r#"roadprof_unsprung_mass_kg{corner="FL"}"#), 40.0);
        assert_eq!(
            value(
                &t,
                r#"roadprof_tyre_stiffness_newtons_per_meter{corner="FL"}"#
            ),
            200_000.0
        );
        assert!(value(&t, r#"roadprof_unsprung_mass_kg{corner="FR"}"#).is_nan());
        let bias = r#"roadprof_body_accelerometer_bias_meters_per_second_squared{corner="#;
        assert_eq!(value(&t, &format!(r#"{bias}"FL"}}"#)), -0.05);
        assert!(value(&t, &format!(r#"{bias}"FR"}}"#)).is_nan());
        assert!(
            value(
                &t,
                r#"roadprof_tyre_stiffness_newtons_per_meter{corner="FR"}"#
            )
            .is_nan()
        );
        // Cumulative counts 2, 3, then 1 after a restart: 2 + 1 + 1 (refits twice that).
        for (series, want) in [
            (r#"roadprof_mass_adaptation_resets_total{corner="FR"}"#, 4.0),
            (r#"roadprof_mass_adaptation_resets_total{corner="RL"}"#, 0.0),
            (r#"roadprof_wheel_refits_total{corner="FR"}"#, 8.0),
            (r#"roadprof_wheel_refit_resets_total{corner="FR"}"#, 4.0),
            (r#"roadprof_wheel_refits_total{corner="RL"}"#, 0.0),
            (r#"roadprof_moving_stops_total{corner="FR"}"#, 4.0),
            (r#"roadprof_moving_stops_total{corner="RL"}"#, 0.0),
        ] {
            assert_eq!(value(&t, series), want, "{series}");
        }
        assert_eq!(
            value(&t, r#"roadprof_service_up{service="classifier"}"#),
            1.0
        );
        assert_eq!(value(&t, r#"roadprof_service_up{service="observer"}"#), 0.0);
        assert_eq!(
            value(
                &t,
                r#"roadprof_heartbeat_age_seconds{service="classifier"}"#
            ),
            0.25
        );
        // Only the finite latency was observed; it falls in the (1.28 ms, 2.56 ms] bucket.
        assert_eq!(value(&t, "roadprof_end_to_end_latency_seconds_count "), 1.0);
        assert_eq!(
            value(
                &t,
                r#"roadprof_end_to_end_latency_seconds_bucket{le="0.00128"}"#
            ),
            0.0
        );
        assert_eq!(
            value(
                &t,
                r#"roadprof_end_to_end_latency_seconds_bucket{le="0.00256"}"#
            ),
            1.0
        );
        assert!(t.ends_with("# EOF\n"));
    }
}
