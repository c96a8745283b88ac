//! Stand-ins for the pipeline, for tests and benchmarks of the gateway alone: a settings
//! responder that acts like observer and classifier (validates with the same types, keeps the
//! effective settings, answers at once), and a state generator.

use roadprof_estimator::iso8608::IsoClass;
use roadprof_estimator::methods::MethodSettings;
use tokio::sync::mpsc;

use crate::model::{Corner, CornerState, EffectiveSettings, ForwardError, SettingsCommand, Status};

/// Answers settings commands like the two services would, until the channel closes. Returns
/// the sender to give the gateway; `effective` starts as given.
pub fn settings_responder(mut effective: EffectiveSettings) -> mpsc::Sender<SettingsCommand> {
    let (tx, mut rx) = mpsc::channel::<SettingsCommand>(8);
    tokio::spawn(async move {
        while let Some(cmd) = rx.recv().await {
            match cmd {
                SettingsCommand::Get { reply } => {
                    let _ = reply.send(Ok(effective.clone()));
                }
                SettingsCommand::Apply { settings, reply } => {
                    let answer = match settings.validate() {
                        Ok(()) => {
                            effective.settings = *settings;
                            Ok(effective.clone())
                        }
                        Err(e) => Err(ForwardError::Refused {
                            service: "observer",
                            field: String::new(),
                            reason: e.to_string(),
                        }),
                    };
                    let _ = reply.send(answer);
                }
            }
        }
    });
    tx
}

/// The default methods with default settings.
pub fn default_effective() -> EffectiveSettings {
    EffectiveSettings {
        observer_method: Default::default(),
        classifier_method: Default::default(),
        settings: MethodSettings::default(),
    }
}

/// A plausible state of `corner` at sample `seq` (200 Hz, 10 m/s) with `class`.
pub fn state(corner: Corner, seq: u64, class: Option<IsoClass>) -> CornerState {
    let t_s = seq as f64 / 200.0;
    CornerState {
        corner,
        seq,
        t_s,
        distance_m: 10.0 * t_s,
        speed_mps: 10.0,
        class,
        gd_n0_m3: class.map_or(f64::NAN, IsoClass::gd_geometric_mean_m3),
        freq_hz: 2.0,
        amplitude_m: 0.005,
        confidence: if class.is_some() { 0.9 } else { 0.0 },
        waviness: if class.is_some() { 2.0 } else { f64::NAN },
        event: None,
        status: if class.is_some() {
            Status::Ok
        } else {
            Status::Settling
        },
        t_ns: 0,
        source_t_ns: 0,
        m_s_kg: 400.0,
        m_us_kg: 40.0,
        k_t_n_per_m: 200_000.0,
        body_accel_bias_mps2: 0.0,
        adaptation_resets: 0,
        wheel_refits: 0,
        wheel_refit_resets: 0,
        moving_stops: 0,
    }
}

/// A loopback TCP port that was free a moment ago (the OS picks it), for tests that must pass
/// a port number to another process or to a Zenoh endpoint.
pub fn free_loopback_port() -> std::io::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}
