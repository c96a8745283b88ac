//! The observer service in-process: a recorded sequence of corner samples (a simulated noisy
//! drive on two corners, with a gap) is pushed through the per-corner adapter running on a
//! real iceoryx2 node in this process, with a live-settings change in the middle. The
//! estimates must be those of the core's `ObserverStage` run offline on the same samples, with
//! the same `seq`s, and the change — several fields in one request — must rebuild the corners
//! once. Service names are unique to the test (own vehicle id and iceoryx2 prefix).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use roadprof_estimator::methods::{MethodSettings, ObserverMethod, build_observer};
use roadprof_estimator::pipeline::ObserverStage;
use roadprof_estimator::sim::{SimulationOptions, build_scenario, simulate};
use roadprof_estimator::vehicle::SensorNoise;
use roadprof_observer::ObserverCorner;
use roadprof_proto::{
    ChannelLimits, Corner, CornerSample, RoadEstimate, ServiceKind, SettingsRequest, names,
    settings_op, settings_status,
};
use roadprof_service::adapter::{CornerAdapter, run};
use roadprof_service::ipc::{Flow, Ipc};
use roadprof_service::stage::Stopped;
use roadprof_service::{BootConfig, flow_of, wire};

const TIMEOUT: Duration = Duration::from_secs(120);

/// What the offline reference says one corner's estimates are: `(seq, aligned road)`, the
/// latter as text (exact: shortest round-trip formatting, NaN included).
type Rows = Vec<(u64, String)>;

fn offline(
    samples: &[CornerSample],
    split: usize,
    before: &MethodSettings,
    after: &MethodSettings,
    vehicle: &roadprof_estimator::vehicle::VehicleConfig,
) -> Rows {
    let mut rows = Rows::new();
    let mut pending = std::collections::VecDeque::new();
    let mut stage =
        ObserverStage::new(build_observer(ObserverMethod::Kalman, vehicle, before).unwrap());
    for (i, s) in samples.iter().enumerate() {
        if i == split {
            // The settings change: held-back outputs flushed, a new observer from here on.
            stage.finish(&mut |a| rows.push((pending.pop_front().unwrap(), format!("{a:?}"))));
            pending.clear();
            stage =
                ObserverStage::new(build_observer(ObserverMethod::Kalman, vehicle, after).unwrap());
        }
        pending.push_back(s.seq);
        if let Some(a) = stage.push(&wire::measurement(s)) {
            rows.push((pending.pop_front().unwrap(), format!("{a:?}")));
        }
    }
    stage.finish(&mut |a| rows.push((pending.pop_front().unwrap(), format!("{a:?}"))));
    rows
}

#[test]
fn recorded_samples_through_the_adapter_equal_the_offline_stage() {
    through_the_adapter(false);
}

/// The same with the input polled in a spin loop (`[realtime] busy_poll`): the same estimates,
/// the settings change answered, the stop flag seen.
#[test]
fn a_busy_polling_adapter_gives_the_same_estimates() {
    through_the_adapter(true);
}

fn through_the_adapter(busy_poll: bool) {
    let mode = if busy_poll { "busy" } else { "event" };
    let id = format!("adapter-{mode}-{}", std::process::id());
    let mut config = BootConfig::default();
    config.pipeline.vehicle_id = id.clone();
    config.pipeline.corners = 2;
    config.pipeline.lossless = true;
    config.realtime.busy_poll = busy_poll;
    config.iceoryx2.prefix = format!("rpt{}obs{mode}", std::process::id());
    let vehicle = config.vehicle().unwrap();

    // The recording: 20 s of a noisy speed step on FL and FR (FR shifted by a few metres of
    // road), FR missing samples 700..720 (a gap the estimates must keep).
    let spec = build_scenario("speed-step", &vehicle, 3).unwrap();
    let options = SimulationOptions::noisy(SensorNoise::REALISTIC, 3);
    let drive = simulate(&spec, &vehicle.quarter_car, &options, None).unwrap();
    let n = drive.samples.len().min(4000);
    let limits = ChannelLimits::DEFAULT;
    let record = |corner: Corner, shift: usize| -> Vec<CornerSample> {
        (0..n)
            .filter(|k| corner == Corner::FL || !(700..720).contains(k))
            .map(|k| {
                let mut m = wire::corner_sample(
                    corner,
                    &drive.samples[(k + shift).min(drive.samples.len() - 1)],
                    &limits,
                );
                m.seq = k as u64;
                m
            })
            .collect()
    };
    let recorded = [record(Corner::FL, 0), record(Corner::FR, 17)];

    // The change sent after the first half: two fields, one request.
    let before = config.method_settings().unwrap();
    let mut after = before.clone();
    after.observer.kalman.smoother_lag_s = before.observer.kalman.smoother_lag_s / 2.0;
    after.observer.kalman.settle_s = before.observer.kalman.settle_s + 1.0;
    let change = serde_json::json!({"observer": {"kalman": {
        "smoother_lag_s": after.observer.kalman.smoother_lag_s,
        "settle_s": after.observer.kalman.settle_s,
    }}});
    let split = 2000; // by seq
    let expected: Vec<Rows> = recorded
        .iter()
        .map(|r| {
            let at = r.iter().position(|s| s.seq >= split as u64).unwrap();
            offline(r, at, &before, &after, &vehicle)
        })
        .collect();

    let ipc = Ipc::new(&config.iceoryx2, &id, "adapter-test").unwrap();
    let estimates = ipc
        .subscriber::<RoadEstimate>(&names::estimates(&id))
        .unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let service = {
        let (config, stop) = (config.clone(), Arc::clone(&stop));
        let vehicle = vehicle.clone();
        let before = before.clone();
        std::thread::spawn(move || {
            let mut adapter =
                CornerAdapter::<ObserverCorner>::new(ObserverMethod::Kalman, vehicle, before)
                    .unwrap();
            let stopped = run(&config, &mut adapter, Some(&stop)).unwrap();
            (stopped, adapter.rebuilds(), adapter.settings().clone())
        })
    };
    let mut samples = ipc
        .publisher::<CornerSample>(&names::samples(&id), flow_of(&config))
        .unwrap();
    assert!(matches!(flow_of(&config), Flow::Lossless(_)));
    let deadline = Instant::now() + TIMEOUT;
    while samples.subscribers() == 0 {
        assert!(Instant::now() < deadline, "the observer never subscribed");
        std::thread::sleep(Duration::from_millis(5));
    }

    let mut got: [Rows; 2] = [Rows::new(), Rows::new()];
    let mut ended = [false; 2];
    let receive = |got: &mut [Rows; 2], ended: &mut [bool; 2]| {
        estimates
            .drain(|e| {
                let c = e.corner as usize;
                if e.is_end_of_drive() {
                    ended[c] = true;
                } else {
                    got[c].push((e.seq, format!("{:?}", wire::aligned_road(e))));
                }
            })
            .unwrap();
    };
    let mut publish = |from: u64, to: u64, got: &mut [Rows; 2], ended: &mut [bool; 2]| {
        for chunk in (from..to).collect::<Vec<_>>().chunks(100) {
            for r in &recorded {
                for s in r.iter().filter(|s| chunk.contains(&s.seq)) {
                    samples.send(*s).unwrap();
                }
            }
            samples.flush().unwrap();
            receive(got, ended);
        }
    };
    publish(0, split as u64, &mut got, &mut ended);
    // Every first-half sample is through the observer before the change (the adapter applies
    // settings between two drains; the test makes "between" a known sample): all but the
    // look-ahead's worth of estimates are out.
    let lag =
        ObserverStage::new(build_observer(ObserverMethod::Kalman, &vehicle, &before).unwrap())
            .lag_samples();
    let want_before: Vec<usize> = recorded
        .iter()
        .map(|r| r.iter().filter(|s| s.seq < split as u64).count() - lag)
        .collect();
    while got.iter().zip(&want_before).any(|(g, w)| g.len() < *w) {
        assert!(
            Instant::now() < deadline,
            "first half not through: {}",
            got[0].len()
        );
        let _ = estimates.wait(Duration::from_millis(50));
        receive(&mut got, &mut ended);
    }
    let mut client = ipc.settings_client(ServiceKind::Observer).unwrap();
    let r = client
        .call(
            SettingsRequest::with_doc(settings_op::APPLY, &change.to_string()).unwrap(),
            TIMEOUT,
        )
        .unwrap();
    assert_eq!(r.status, settings_status::OK, "{}", r.message());
    assert_eq!(r.changes, 1);
    publish(split as u64, n as u64, &mut got, &mut ended);
    for corner in [Corner::FL, Corner::FR] {
        let mut m = CornerSample::end_of_drive(corner, 0.0);
        m.seq = n as u64;
        samples.send(m).unwrap();
    }
    samples.flush().unwrap();
    while !(ended[0] && ended[1]) {
        assert!(Instant::now() < deadline, "no end of drive");
        let _ = estimates.wait(Duration::from_millis(50));
        receive(&mut got, &mut ended);
    }
    stop.store(true, Ordering::Relaxed);
    let (stopped, rebuilds, settings) = service.join().unwrap();
    assert_eq!(stopped, Stopped::Requested);
    assert_eq!(rebuilds, 1, "one request, one rebuild");
    assert_eq!(settings, after);
    for (c, (g, e)) in got.iter().zip(&expected).enumerate() {
        assert_eq!(g.len(), e.len(), "corner {c}: estimates");
        for (k, (a, b)) in g.iter().zip(e).enumerate() {
            assert_eq!(a, b, "corner {c}, estimate {k}");
        }
    }
    // The gap is passed on as the same gap.
    assert!(!got[1].iter().any(|(s, _)| (700..720).contains(s)));
    assert!(got[1].iter().any(|(s, _)| *s == 720));
}
