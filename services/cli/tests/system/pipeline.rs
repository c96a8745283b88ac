//! Multi-process tests: the real `roadprof` binary, its acquisition, observer and classifier
//! services (`roadprof service <name>`) as separate processes talking over iceoryx2. Each test has its own vehicle id and
//! iceoryx2 prefix (so they run in parallel), every wait has a timeout, and no assertion is
//! about time.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::common;
use common::*;
use roadprof_proto::{ServiceKind, SettingsRequest, settings_op, settings_status};
use roadprof_service::Ipc;
use roadprof_service::config::IpcConfig;

const LONG: Duration = Duration::from_secs(300);
const SHORT: Duration = Duration::from_secs(60);

fn args(list: &[&str], id: &str) -> Vec<String> {
    let mut v: Vec<String> = list.iter().map(|s| s.to_string()).collect();
    v.extend(ipc_args(id));
    v
}

fn csv_arg(p: &Path) -> String {
    format!("csv:{}", p.display())
}

/// Starts `roadprof up` replaying `drive` lossless (`--rate max`) on `corners` corners, quiet,
/// with `extra` options and the iceoryx2 options `ipc`.
fn up_csv(drive: &Path, corners: &str, extra: &[&str], ipc: &[String]) -> Proc {
    let source = csv_arg(drive);
    let mut a: Vec<String> = [
        "up",
        "--source",
        &source,
        "--rate",
        "max",
        "--corners",
        corners,
        "--quiet",
    ]
    .iter()
    .chain(extra)
    .map(|s| s.to_string())
    .collect();
    a.extend_from_slice(ipc);
    Proc::start(roadprof(), &a)
}

fn assert_clean(id: &str) {
    let left = leftovers(&prefix(id));
    assert!(left.is_empty(), "iceoryx2 files left behind: {left:?}");
}

#[test]
fn replay_through_the_services_equals_offline_replay_bit_for_bit() {
    let id = unique("exact");
    let dir = scratch(&id);
    let full = simulate(&dir, "full", "speed-step", 5);
    let drive = dir.join("drive.csv");
    // Missing observations (NaN, inf, empty) are part of the contract too.
    edit_csv(&full, &drive, 6000, &|i, col| match (i, col) {
        (1000, "z_def") => Some("nan".into()),
        (1001, "zdd_s") => Some("inf".into()),
        (2000, "f_damper") => Some(String::new()),
        _ => None,
    });
    let (a, b, tapped) = offline_and_through_the_services(&dir, &drive, &id);
    assert_eq!(a.len(), b.len(), "row counts differ");
    assert!(a == b, "the services' states differ from offline replay");
    assert!(tapped.contains("6000 rows"), "{tapped}");
    assert!(tapped.contains("0 lost"), "{tapped}");
    assert_clean(&id);
}

/// One-corner `drive` replayed offline and through the services of test `id` (`up` with a
/// `tap states` beside it): the estimate CSV of each, the tap's without its corner column,
/// and what the tap said.
fn offline_and_through_the_services(
    dir: &Path,
    drive: &Path,
    id: &str,
) -> (String, String, String) {
    let reference = dir.join("reference.csv");
    replay(drive, &reference);
    let got = dir.join("states.csv");
    let mut tapper = tap("states", &got, &whole_drive("1"), id);
    let mut up = up_csv(drive, "1", &[], &ipc_args(id));
    assert_eq!(up.wait_exit(LONG), Some(0), "{}", up.text());
    assert_eq!(tapper.wait_exit(SHORT), Some(0), "{}", tapper.text());
    let offline = std::fs::read_to_string(&reference).unwrap();
    (offline, without_corner(&got, "FL"), tapper.text())
}

#[test]
fn the_body_accelerometer_bias_read_off_a_stop_reaches_the_states_as_offline() {
    let id = unique("zbias");
    let dir = scratch(&id);
    // 50 s of the urban drive around its one stop (samples 33 344–34 397 at seed 3), the body
    // accelerometer reading 0.1 m/s² high throughout.
    let full = simulate(&dir, "full", "urban", 3);
    let text = std::fs::read_to_string(&full).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    let at = header.split(',').position(|h| h == "zdd_s").unwrap();
    let mut out = format!("{header}\n");
    for line in lines.skip(30_000).take(10_000) {
        let mut f: Vec<String> = line.split(',').map(str::to_string).collect();
        f[at] = (f[at].parse::<f64>().unwrap() + 0.1).to_string();
        out += &f.join(",");
        out.push('\n');
    }
    let drive = dir.join("drive.csv");
    std::fs::write(&drive, out).unwrap();
    let (a, b, _) = offline_and_through_the_services(&dir, &drive, &id);
    assert!(a == b, "the services' states differ from offline replay");
    // Nothing is taken off before the stop; after it, the bias is.
    let names: Vec<&str> = a.lines().next().unwrap().split(',').collect();
    let col = names
        .iter()
        .position(|n| *n == "body_accel_bias_mps2")
        .unwrap();
    let bias = |line: &str| -> f64 { line.split(',').nth(col).unwrap().parse().unwrap() };
    assert_eq!(bias(a.lines().nth(1).unwrap()), 0.0);
    let last = bias(a.lines().last().unwrap());
    assert!((last - 0.1).abs() < 0.005, "0.1 m/s² read as {last}");
    assert_clean(&id);
}

/// A `tap states` file without its first column (checked to be the corner `corner` on every
/// row): the bytes `roadprof replay` writes.
fn without_corner(tapped: &Path, corner: &str) -> String {
    let text = std::fs::read_to_string(tapped).unwrap();
    let mut out = String::with_capacity(text.len());
    for (i, line) in text.lines().enumerate() {
        let (c, rest) = line.split_once(',').unwrap();
        assert_eq!(c, if i == 0 { "corner" } else { corner }, "{line}");
        out.push_str(rest);
        out.push('\n');
    }
    out
}

fn pid_of(p: &mut Proc, service: &str) -> u32 {
    let line = p.wait_line(&format!("roadprof-{service}["), SHORT);
    let start = line.find('[').unwrap() + 1;
    let end = line.find(']').unwrap();
    line[start..end].parse().unwrap()
}

#[test]
fn sigkilled_observer_is_restarted_and_the_gap_is_counted() {
    let id = unique("kill");
    let dir = scratch(&id);
    let got = dir.join("states.csv");
    let mut tapper = tap(
        "states",
        &got,
        &["--corner", "FL", "--until-end", "--timeout", "120"],
        &id,
    );
    let duration_s = 12;
    let mut up = Proc::start(
        roadprof(),
        &args(
            &[
                "up",
                "--duration",
                &duration_s.to_string(),
                "--corners",
                "2",
                "--quiet",
            ],
            &id,
        ),
    );
    up.wait_line("running for vehicle", SHORT);
    let observer = pid_of(&mut up, "observer");
    let classifier = pid_of(&mut up, "classifier");
    // Let states flow for a while, then kill the observer mid-drive.
    std::thread::sleep(Duration::from_secs(3));
    signal(observer, "KILL");
    let crashed = up.wait_line("observer crashed", SHORT);
    assert!(
        crashed.contains("signal 9") && crashed.contains("restarting in 100 ms"),
        "{crashed}"
    );
    let restarted = up.wait_line("observer restarted", SHORT);
    assert!(!restarted.contains(&format!("pid {observer}")));
    assert_eq!(up.wait_exit(LONG), Some(0), "{}", up.text());
    assert_eq!(tapper.wait_exit(SHORT), Some(0), "{}", tapper.text());
    let log = up.text();
    assert!(!log.contains("classifier crashed"), "{log}");
    // The classifier kept its process and resumed: states after the gap, up to the end.
    assert!(
        log.contains(&format!("roadprof-classifier[{classifier}]: stopped")),
        "{log}"
    );
    let summary = tapper.wait_line("rows from", SHORT);
    let rows = number_before(&summary, "rows");
    let lost = number_before(&summary, "lost");
    assert!(lost > 0, "the restart must show as a seq gap: {summary}");
    assert_eq!(rows + lost, duration_s * 200 + 1, "{summary}");
    let text = std::fs::read_to_string(&got).unwrap();
    let last_t: f64 = text
        .lines()
        .last()
        .unwrap()
        .split(',')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    assert!(
        (last_t - duration_s as f64).abs() < 1e-9,
        "last state at {last_t}"
    );
    let gaps = up.wait_line("state seq gaps", SHORT);
    assert!(number_after(&gaps, "state seq gaps") > 0, "{gaps}");
    assert_clean(&id);
}

#[test]
fn a_stopped_subscriber_never_blocks_the_publisher_and_its_losses_are_counted() {
    let id = unique("slow");
    let dir = scratch(&id);
    let slow_out = dir.join("slow.csv");
    let mut slow = tap("samples", &slow_out, &whole_drive("2"), &id);
    signal(slow.child.id(), "STOP");
    let fast_out = dir.join("fast.csv");
    let mut fast = tap(
        "states",
        &fast_out,
        &["--corner", "FL", "--count", "3000"],
        &id,
    );
    // 20 s of drive at 1000 samples/s per corner, 2 corners: far more than the stopped
    // subscriber's 4096-message buffer.
    let mut up = Proc::start(
        roadprof(),
        &args(
            &[
                "up",
                "--duration",
                "20",
                "--rate",
                "1000",
                "--corners",
                "2",
                "--quiet",
            ],
            &id,
        ),
    );
    // Resume the stopped subscriber only once the pipeline has gone well past its buffer.
    assert_eq!(fast.wait_exit(LONG), Some(0), "{}", fast.text());
    signal(slow.child.id(), "CONT");
    assert_eq!(up.wait_exit(LONG), Some(0), "{}", up.text());
    assert_eq!(slow.wait_exit(LONG), Some(0), "{}", slow.text());
    let total = 2 * (20 * 200 + 1);
    // The pipeline lost nothing.
    let gaps = up.wait_line("state seq gaps", SHORT);
    assert_eq!(number_after(&gaps, "state seq gaps"), 0, "{gaps}");
    assert_eq!(number_after(&gaps, "states"), total, "{gaps}");
    // The stopped subscriber missed messages, and counted exactly those.
    let summary = slow.wait_line("rows from", SHORT);
    let rows = number_before(&summary, "rows");
    let lost = number_before(&summary, "lost");
    assert!(lost > 0, "{summary}");
    assert_eq!(rows + lost, total, "{summary}");
    assert_clean(&id);
}

#[test]
fn bad_channels_are_flagged_counted_and_never_propagated() {
    let id = unique("nan");
    let dir = scratch(&id);
    let full = simulate(&dir, "full", "speed-step", 7);
    let drive = dir.join("drive.csv");
    edit_csv(&full, &drive, 3000, &|i, col| match (i, col) {
        (500, "z_def") => Some("nan".into()),
        (501, "zdd_us") => Some("-inf".into()),
        (502, "z_def") => Some("5.0".into()),
        (503, "f_damper") => Some("1e9".into()),
        _ => None,
    });
    let samples = dir.join("samples.csv");
    let states = dir.join("states.csv");
    let mut tap_samples = tap("samples", &samples, &whole_drive("1"), &id);
    let mut tap_states = tap("states", &states, &whole_drive("1"), &id);
    let mut up = up_csv(&drive, "1", &[], &ipc_args(&id));
    assert_eq!(up.wait_exit(LONG), Some(0), "{}", up.text());
    assert_eq!(tap_samples.wait_exit(SHORT), Some(0));
    assert_eq!(tap_states.wait_exit(SHORT), Some(0));
    assert!(
        up.text().contains("4 with missing/out-of-range channels"),
        "{}",
        up.text()
    );
    // On the wire: flagged, in the right channel.
    let (names, rows) = read_table(&samples);
    let col = names.iter().position(|c| c == "invalid").unwrap();
    let invalid: Vec<u32> = rows.iter().map(|r| r[col].parse().unwrap()).collect();
    assert_eq!(invalid.len(), 3000);
    let flagged: Vec<(usize, u32)> = invalid
        .iter()
        .copied()
        .enumerate()
        .filter(|(_, b)| *b != 0)
        .collect();
    use roadprof_proto::channel;
    assert_eq!(
        flagged,
        vec![
            (500, u32::from(channel::Z_DEF)),
            (501, u32::from(channel::ZDD_US)),
            (502, u32::from(channel::Z_DEF)),
            (503, u32::from(channel::F_DAMPER)),
        ]
    );
    // Downstream: every number finite, one state per sample.
    let text = std::fs::read_to_string(&states).unwrap();
    let mut rows = 0;
    let header: Vec<&str> = text.lines().next().unwrap_or_default().split(',').collect();
    for line in text.lines().skip(1) {
        rows += 1;
        for (k, f) in line.split(',').enumerate() {
            if matches!(header.get(k), Some(&("corner" | "class" | "event"))) {
                continue; // text columns
            }
            let v: f64 = f.parse().unwrap_or_else(|_| panic!("{f:?} in {line}"));
            assert!(v.is_finite(), "non-finite {f} in {line}");
        }
    }
    assert_eq!(rows, 3000);
    assert_clean(&id);
}

#[test]
fn a_csv_error_stops_the_source_with_a_clear_message() {
    let id = unique("csverr");
    let dir = scratch(&id);
    let full = simulate(&dir, "full", "speed-step", 8);
    let drive = dir.join("drive.csv");
    edit_csv(&full, &drive, 1000, &|i, col| {
        (i == 300 && col == "zdd_s").then(|| "abc".into())
    });
    let states = dir.join("states.csv");
    let mut tap_states = tap("states", &states, &whole_drive("1"), &id);
    let mut up = up_csv(&drive, "1", &[], &ipc_args(&id));
    assert_eq!(up.wait_exit(LONG), Some(1), "{}", up.text());
    let log = up.text();
    assert!(
        log.contains("drive.csv:302: column 'zdd_s': 'abc' is not a number"),
        "{log}"
    );
    assert!(log.contains("acquisition ended (exit status 2)"), "{log}");
    assert!(!log.contains("crashed"), "{log}");
    // The rows before the error went through and were flushed.
    assert_eq!(tap_states.wait_exit(SHORT), Some(0));
    assert!(
        tap_states.text().contains("300 rows"),
        "{}",
        tap_states.text()
    );
    assert_clean(&id);
}

#[test]
fn two_vehicles_on_one_host_do_not_see_each_other() {
    let a = unique("veha");
    let b = unique("vehb");
    let dir = scratch(&a);
    // Same iceoryx2 prefix, different vehicle ids: separated by the service names alone.
    let shared = vec!["--iox-prefix".to_string(), prefix(&a)];
    let with = |list: &[&str], vid: &str| -> Vec<String> {
        let mut v: Vec<String> = list.iter().map(|s| s.to_string()).collect();
        v.extend(["--vehicle-id".into(), vid.into()]);
        v.extend(shared.clone());
        v
    };
    let mut drives = Vec::new();
    for (k, vid) in [&a, &b].into_iter().enumerate() {
        let full = simulate(&dir, &format!("full{k}"), "speed-step", 20 + k as u64);
        let drive = dir.join(format!("drive{k}.csv"));
        edit_csv(&full, &drive, 3000, &|_, _| None);
        let reference = dir.join(format!("ref{k}.csv"));
        replay(&drive, &reference);
        let out = dir.join(format!("states{k}.csv"));
        let tap_args = with(
            &[
                "tap",
                "states",
                "--out",
                &out.display().to_string(),
                "--until-end",
                "--timeout",
                "120",
                "--corners",
                "1",
            ],
            vid,
        );
        let mut t = Proc::start(roadprof(), &tap_args);
        t.wait_line("tap: subscribed", SHORT);
        drives.push((drive, reference, out, t, vid.clone()));
    }
    let mut ups: Vec<Proc> = drives
        .iter()
        .map(|(drive, _, _, _, vid)| up_csv(drive, "1", &[], &with(&[], vid)))
        .collect();
    for up in &mut ups {
        assert_eq!(up.wait_exit(LONG), Some(0), "{}", up.text());
    }
    for (_, reference, out, t, _) in &mut drives {
        assert_eq!(t.wait_exit(SHORT), Some(0), "{}", t.text());
        assert!(std::fs::read_to_string(&*reference).unwrap() == without_corner(out, "FL"));
    }
    assert!(std::fs::read_to_string(&drives[0].1).unwrap() != without_corner(&drives[1].2, "FL"));
    assert_clean(&a);
}

#[test]
fn live_settings_are_validated_applied_and_answered_with_effective_values() {
    let id = unique("live");
    let mut observer = Proc::start(
        roadprof(),
        &service_args("observer", args(&["--corners", "1"], &id)),
    );
    observer.wait_line("ready", SHORT);
    {
        let cfg = IpcConfig {
            prefix: prefix(&id),
            ..IpcConfig::default()
        };
        let ipc = Ipc::new(&cfg, &id, "settings-test").unwrap();
        let mut client = ipc.settings_client(ServiceKind::Observer).unwrap();
        let mut call = |op, doc: serde_json::Value| {
            let req = if op == settings_op::GET {
                SettingsRequest::get()
            } else {
                SettingsRequest::with_doc(op, &doc.to_string()).unwrap()
            };
            client.call(req, SHORT).unwrap()
        };
        let lag = |r: &roadprof_proto::SettingsResponse| -> f64 {
            let v: serde_json::Value = serde_json::from_str(r.doc()).unwrap();
            v["observer"]["kalman"]["smoother_lag_s"].as_f64().unwrap()
        };
        let settle = |r: &roadprof_proto::SettingsResponse| -> f64 {
            let v: serde_json::Value = serde_json::from_str(r.doc()).unwrap();
            v["observer"]["kalman"]["settle_s"].as_f64().unwrap()
        };
        let v0 = call(settings_op::GET, serde_json::Value::Null);
        assert_eq!(v0.status, settings_status::OK);
        let (lag0, settle0) = (lag(&v0), settle(&v0));
        // Two fields in one request: one change.
        let set = call(
            settings_op::APPLY,
            serde_json::json!({"observer": {"kalman": {
                "smoother_lag_s": lag0 + 0.1, "settle_s": settle0 + 1.0
            }}}),
        );
        assert_eq!(set.status, settings_status::OK, "{}", set.message());
        assert_eq!((lag(&set), settle(&set)), (lag0 + 0.1, settle0 + 1.0));
        assert_eq!(set.changes, 1);
        // One good and one bad field: nothing applies, the bad one is named.
        let bad = call(
            settings_op::APPLY,
            serde_json::json!({"observer": {"kalman": {"smoother_lag_s": -5.0, "settle_s": 9.0}}}),
        );
        assert_eq!(bad.status, settings_status::REJECTED);
        assert_eq!(
            bad.field(),
            "observer.kalman.smoother_lag_s",
            "{}",
            bad.message()
        );
        assert_eq!(
            (lag(&bad), settle(&bad)),
            (lag0 + 0.1, settle0 + 1.0),
            "a rejected change reports the unchanged values"
        );
        let after = call(settings_op::GET, serde_json::Value::Null);
        assert_eq!(settle(&after), settle0 + 1.0);
        assert_eq!(after.changes, 1, "the rejected change altered nothing");
        let other = call(
            settings_op::APPLY,
            serde_json::json!({"classifier": {"spatial": {"block_m": 10.0}}}),
        );
        assert_eq!(other.status, settings_status::REJECTED);
        let unknown = call(
            settings_op::CHECK,
            serde_json::json!({"observer": {"kalman": {"no_such": 1}}}),
        );
        assert_eq!(unknown.status, settings_status::UNKNOWN_FIELD);
        assert_eq!(unknown.field(), "observer.kalman.no_such");
    }
    signal(observer.child.id(), "TERM");
    assert_eq!(observer.wait_exit(SHORT), Some(0), "{}", observer.text());
    let log = observer.text();
    assert_eq!(
        log.matches("settings applied (change ").count(),
        1,
        "one request, one change: {log}"
    );
    assert!(log.contains("settings refused: "), "{log}");
    assert_clean(&id);
}

/// Lossless flow on four corners: every link must connect before its first burst fills a
/// buffer, and a long burst must wake its consumer before the publisher waits on it (both
/// lost states here once: ~15 % with gaps, or a pipeline that did not drain).
#[test]
fn a_csv_pushed_on_four_corners_at_max_rate_loses_no_state() {
    let id = unique("four");
    let dir = scratch(&id);
    let full = simulate(&dir, "full", "random-iso", 11);
    let drive = dir.join("drive.csv");
    let rows = 6000;
    edit_csv(&full, &drive, rows, &|_, _| None);
    // The whole default pipeline, gateway included (on its own ports), as `roadprof up` runs it.
    let config = dir.join("roadprof.toml");
    std::fs::write(
        &config,
        format!(
            "[gateway.http]\nlisten = \"127.0.0.1:{}\"\n[gateway.zenoh]\nlisten = [\"tcp/127.0.0.1:{}\"]\n",
            free_port(),
            free_port()
        ),
    )
    .unwrap();
    let states = dir.join("states.csv");
    let mut extra = whole_drive("4").to_vec();
    extra.push("--latency");
    let mut tapper = tap("states", &states, &extra, &id);
    let mut up = up_csv(
        &drive,
        "4",
        &["--config", &config.display().to_string()],
        &ipc_args(&id),
    );
    assert_eq!(up.wait_exit(LONG), Some(0), "{}", up.text());
    assert_eq!(tapper.wait_exit(SHORT), Some(0), "{}", tapper.text());
    let log = up.text();
    assert!(
        log.contains("live page"),
        "the gateway must be part of the run: {log}"
    );
    // Every state of every corner arrived, at `up` and at an independent tap, counted by seq.
    let gaps = up.wait_line("state seq gaps", SHORT);
    assert_eq!(
        number_after(&gaps, "state seq gaps"),
        0,
        "{gaps}\n{}",
        up.text()
    );
    assert_eq!(number_after(&gaps, "states"), 4 * rows as u64, "{gaps}");
    let summary = tapper.wait_line("rows from", SHORT);
    assert_eq!(
        number_before(&summary, "rows"),
        4 * rows as u64,
        "{summary}"
    );
    assert_eq!(number_before(&summary, "lost"), 0, "{summary}");
    // The latency without the burst each corner's end marker releases (its look-ahead): the
    // two parts make up every state.
    let live = tapper.wait_line("without the end-of-drive flush", SHORT);
    let flushed = number_after(&live, "flush (");
    assert!(flushed > 0 && flushed < 4 * rows as u64, "{live}");
    assert_eq!(
        flushed + number_after(&live, "over"),
        4 * rows as u64,
        "{live}"
    );
    let text = std::fs::read_to_string(&states).unwrap();
    for corner in ["FL", "FR", "RL", "RR"] {
        let n = text
            .lines()
            .filter(|l| l.starts_with(&format!("{corner},")))
            .count();
        assert_eq!(n, rows, "{corner}");
    }
    assert_clean(&id);
}

/// Scheduler policy, real-time priority, allowed cores and locked memory of `pid`, from /proc.
fn sched_of(pid: u32) -> (u32, u32, String, u64) {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    // Fields after the parenthesised command name: state is field 3, rt_priority 40, policy 41.
    let after = &stat[stat.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = after.split_whitespace().collect();
    let rt_priority = f[40 - 3].parse().unwrap();
    let policy = f[41 - 3].parse().unwrap();
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let field = |key: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(key))
            .unwrap()
            .trim()
            .to_string()
    };
    let locked_kb = field("VmLck:")
        .trim_end_matches(" kB")
        .trim()
        .parse()
        .unwrap();
    (policy, rt_priority, field("Cpus_allowed_list:"), locked_kb)
}

#[test]
fn real_time_options_are_applied_where_permitted_and_reported_either_way() {
    let id = unique("rt");
    let mut up = Proc::start(
        roadprof(),
        &args(
            &[
                "up",
                "--duration",
                "8",
                "--corners",
                "1",
                "--quiet",
                "--no-gateway",
                "--rt-priority",
                "10",
                "--cpus",
                "0",
                "--lock-memory",
            ],
            &id,
        ),
    );
    up.wait_line("running for vehicle", SHORT);
    for service in ["observer", "classifier", "acquisition"] {
        let pid = pid_of(&mut up, service);
        let me = format!("roadprof-{service}[{pid}]: real time: ");
        // The three lines come in this order: scheduler, cores, memory.
        let memory = up.wait_line(&format!("{me}memory"), SHORT);
        let text = up.text();
        let line = |what: &str| {
            text.lines()
                .find(|l| l.starts_with(&me) && l.contains(what))
                .unwrap_or_else(|| panic!("no {what:?} line of {service}: {text}"))
                .to_string()
        };
        let fifo = line("SCHED_FIFO");
        let cores = line("to cores");
        let (policy, priority, allowed, locked_kb) = sched_of(pid);
        // What the service says is what the kernel has: SCHED_FIFO = policy 1.
        if fifo.ends_with("SCHED_FIFO priority 10") {
            assert_eq!((policy, priority), (1, 10), "{fifo}");
        } else {
            assert!(fifo.contains("not set"), "{fifo}");
            assert_eq!(policy, 0, "{fifo}");
        }
        if cores.ends_with("pinned to cores 0") {
            assert_eq!(allowed, "0", "{cores}");
        } else {
            assert!(cores.contains("not pinned"), "{cores}");
        }
        if memory.ends_with("memory locked") {
            assert!(locked_kb > 0, "{memory}");
        } else {
            assert!(memory.contains("not locked"), "{memory}");
            assert_eq!(locked_kb, 0, "{memory}");
        }
    }
    assert_eq!(up.wait_exit(LONG), Some(0), "{}", up.text());
    assert_clean(&id);
}

/// The observer keeps its design in the cache folder and the next start reads it back; a
/// damaged file is reported, solved again and rewritten.
/// `roadprof up` on one corner at 1 kHz for `duration_s` s of the simulated drive, quiet,
/// without the gateway, the observer's designs kept in `cache`.
fn up_at_1khz(id: &str, cache: &Path, duration_s: u32) -> Proc {
    let duration = duration_s.to_string();
    let list = [
        "up",
        "--duration",
        &duration,
        "--corners",
        "1",
        "--sample-rate",
        "1000",
        "--quiet",
        "--no-gateway",
        "--design-cache",
        cache.to_str().unwrap(),
    ];
    Proc::start(roadprof(), &args(&list, id))
}

#[test]
fn the_observer_keeps_its_design_and_reads_it_at_the_next_start() {
    let id = unique("designcache");
    let dir = scratch(&id);
    let cache = dir.join("designs");
    let run = |expect: &str| {
        let mut up = up_at_1khz(&id, &cache, 2);
        up.wait_line(expect, LONG);
        assert_eq!(up.wait_exit(LONG), Some(0), "{}", up.text());
        up.text()
    };
    // The classifier needs the observer's design too (its transfer): whichever of the two
    // starts first solves and keeps it, the other reads it.
    let first = run("design kept in the cache");
    assert_eq!(
        first.matches("design kept in the cache").count(),
        1,
        "{first}"
    );
    let files: Vec<PathBuf> = std::fs::read_dir(&cache)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 1, "one design, no temporary left: {files:?}");
    let second = run("design read from the cache");
    assert!(!second.contains("design kept in the cache"), "{second}");
    // A damaged file: said, solved again, rewritten.
    let mut bytes = std::fs::read(&files[0]).unwrap();
    bytes[100] ^= 0x10;
    std::fs::write(&files[0], &bytes).unwrap();
    let third = run("design kept in the cache");
    assert!(third.contains("checksum mismatch"), "{third}");
    run("design read from the cache");
    assert_clean(&id);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A live change that needs a new Kalman design at 1 kHz (a new road prior: new Riccati
/// solutions, not in the design cache) is designed on a thread of its own: estimates keep
/// coming while the request waits for its answer, none is lost, and the change is applied.
#[test]
fn a_settings_change_is_designed_while_the_samples_flow() {
    use roadprof_proto::RoadEstimate;
    let id = unique("livedesign");
    let dir = scratch(&id);
    let mut up = up_at_1khz(&id, &dir.join("designs"), 60);
    let cfg = IpcConfig {
        prefix: prefix(&id),
        ..IpcConfig::default()
    };
    let ipc = Ipc::new(&cfg, &id, "livedesign-test").unwrap();
    let estimates = ipc
        .subscriber::<RoadEstimate>(&roadprof_proto::names::estimates(&id))
        .unwrap();
    let mut seqs: Vec<u64> = Vec::new();
    let drain = |seqs: &mut Vec<u64>| {
        estimates
            .drain(|e| {
                if !e.is_end_of_drive() {
                    seqs.push(e.seq);
                }
            })
            .unwrap();
    };
    eventually("the first estimates", LONG, || {
        let _ = estimates.wait(Duration::from_millis(20));
        drain(&mut seqs);
        (seqs.len() > 100).then_some(())
    });

    let caller = {
        let (cfg, id) = (cfg.clone(), id.clone());
        std::thread::spawn(move || {
            let ipc = Ipc::new(&cfg, &id, "livedesign-client").unwrap();
            let mut client = ipc.settings_client(ServiceKind::Observer).unwrap();
            let doc = serde_json::json!({"observer": {"kalman": {"prior_gd_n0_m3": 2048e-6}}});
            let req = SettingsRequest::with_doc(settings_op::APPLY, &doc.to_string()).unwrap();
            client.call(req, LONG).unwrap()
        })
    };
    // Estimates received while the request is out: a design on the sample path would stop
    // them all until the answer (a 1 kHz design takes hundreds of samples' time).
    let before = seqs.len();
    while !caller.is_finished() {
        let _ = estimates.wait(Duration::from_millis(5));
        drain(&mut seqs);
    }
    let during = seqs.len() - before;
    let resp = caller.join().unwrap();
    assert_eq!(resp.status, settings_status::OK, "{}", resp.message());
    assert_eq!(resp.changes, 1);
    let v: serde_json::Value = serde_json::from_str(resp.doc()).unwrap();
    assert_eq!(
        v["observer"]["kalman"]["prior_gd_n0_m3"].as_f64(),
        Some(2048e-6)
    );
    assert!(
        during >= 20,
        "only {during} estimates while the change was designed"
    );
    // And after it, estimates from the new design, with no gap in the sequence.
    let after = seqs.len();
    eventually("estimates after the change", LONG, || {
        let _ = estimates.wait(Duration::from_millis(20));
        drain(&mut seqs);
        (seqs.len() > after + 100).then_some(())
    });
    let gaps: Vec<(u64, u64)> = seqs
        .windows(2)
        .filter(|w| w[1] != w[0] + 1)
        .map(|w| (w[0], w[1]))
        .collect();
    assert!(gaps.is_empty(), "gaps in the estimates: {gaps:?}");
    eprintln!("{during} estimates while the change was designed");
    drop(estimates);
    drop(ipc);
    signal(up.child.id(), "INT");
    assert!(up.wait_exit(LONG).is_some(), "{}", up.text());
    let log = up.text();
    assert!(log.contains("settings applied (change 1)"), "{log}");
    assert_clean(&id);
    let _ = std::fs::remove_dir_all(&dir);
}
