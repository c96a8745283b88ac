//! Live settings: a path-addressed, validated change of the method settings.
//!
//! A request names a setting by its path in the method-settings TOML
//! (`observer.kalman.smoother_lag_s`). The change is made on a copy, the copy is validated
//! by the core (`MethodSettings::validate`) and by building the service's stage from it; only
//! if all of that succeeds does the service swap it in, between two samples. A rejected change
//! alters nothing; every answer carries the effective value.

use roadprof_estimator::methods::MethodSettings;
use roadprof_proto::{SettingsRequest, SettingsResponse, settings_op, settings_status};

/// Leaf names the services set themselves (from the vehicle or the method name).
const NOT_LIVE: [&str; 2] = ["road_scale", "mode"];

/// The outcome of a request.
pub struct Outcome {
    /// The answer.
    pub response: SettingsResponse,
    /// The new settings when the request changed something (already validated and built).
    pub changed: Option<MethodSettings>,
}

/// The settings a service runs with, and its group (`observer` or `classifier`).
#[derive(Debug, Clone)]
pub struct LiveSettings {
    group: &'static str,
    /// Current settings.
    pub settings: MethodSettings,
    /// Changes applied so far.
    pub changes: u64,
}

fn lookup<'a>(v: &'a toml::Value, path: &[&str]) -> Option<&'a toml::Value> {
    path.iter().try_fold(v, |node, part| node.get(*part))
}

fn lookup_mut<'a>(v: &'a mut toml::Value, path: &[&str]) -> Option<&'a mut toml::Value> {
    path.iter().try_fold(v, |node, part| node.get_mut(*part))
}

fn as_number(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Float(f) => Some(*f),
        toml::Value::Integer(i) => Some(*i as f64),
        toml::Value::Boolean(b) => Some(f64::from(u8::from(*b))),
        _ => None,
    }
}

impl LiveSettings {
    /// Settings of the `group` service starting from `settings`.
    pub fn new(group: &'static str, settings: MethodSettings) -> Self {
        LiveSettings {
            group,
            settings,
            changes: 0,
        }
    }

    fn reply(&self, req: &SettingsRequest, status: u8, value: f64, msg: &str) -> Outcome {
        let mut response = SettingsResponse::new(req.seq, req.key(), status, value, msg);
        response.changes = self.changes;
        Outcome {
            response,
            changed: None,
        }
    }

    /// Handles `req`; `try_build` must build the service's stage from the candidate settings
    /// (so that an accepted change is one the service can run) and say why not otherwise.
    /// On success the caller swaps in `Outcome::changed`; [`LiveSettings`] records it.
    pub fn handle(
        &mut self,
        req: &SettingsRequest,
        try_build: impl FnOnce(&MethodSettings) -> Result<(), String>,
    ) -> Outcome {
        let key = req.key().trim();
        let path: Vec<&str> = key.split('.').collect();
        if path.first() != Some(&self.group) || path.len() < 2 || path.iter().any(|p| p.is_empty())
        {
            return self.reply(
                req,
                settings_status::REJECTED,
                0.0,
                &format!(
                    "this is the {} service: keys start with '{}.'",
                    self.group, self.group
                ),
            );
        }
        let Ok(mut tree) = toml::Value::try_from(&self.settings) else {
            return self.reply(
                req,
                settings_status::REJECTED,
                0.0,
                "settings not encodable",
            );
        };
        let Some(current) = lookup(&tree, &path).cloned() else {
            return self.reply(req, settings_status::UNKNOWN_KEY, 0.0, "no such setting");
        };
        let Some(current_value) = as_number(&current) else {
            return self.reply(
                req,
                settings_status::REJECTED,
                0.0,
                "not a number: not live-tunable (use the settings file)",
            );
        };
        if req.op == settings_op::GET {
            return self.reply(req, settings_status::OK, current_value, "");
        }
        if req.op != settings_op::SET {
            return self.reply(req, settings_status::REJECTED, current_value, "unknown op");
        }
        if path.last().is_some_and(|leaf| NOT_LIVE.contains(leaf)) {
            return self.reply(
                req,
                settings_status::REJECTED,
                current_value,
                "set by the vehicle / method name, not tunable",
            );
        }
        let v = req.value;
        if !v.is_finite() {
            return self.reply(req, settings_status::REJECTED, current_value, "not finite");
        }
        let (new_value, coerced) = match current {
            toml::Value::Float(_) => (toml::Value::Float(v), false),
            toml::Value::Integer(_) => {
                let r = v.round();
                if !(-9.0e15..=9.0e15).contains(&r) {
                    return self.reply(req, settings_status::REJECTED, current_value, "too large");
                }
                (toml::Value::Integer(r as i64), r != v)
            }
            toml::Value::Boolean(_) => {
                if v != 0.0 && v != 1.0 {
                    return self.reply(
                        req,
                        settings_status::REJECTED,
                        current_value,
                        "a switch: 0 or 1",
                    );
                }
                (toml::Value::Boolean(v == 1.0), false)
            }
            _ => {
                return self.reply(
                    req,
                    settings_status::REJECTED,
                    current_value,
                    "not a number",
                );
            }
        };
        if let Some(slot) = lookup_mut(&mut tree, &path) {
            *slot = new_value;
        }
        let candidate: MethodSettings = match tree.try_into() {
            Ok(s) => s,
            Err(e) => {
                return self.reply(
                    req,
                    settings_status::REJECTED,
                    current_value,
                    &format!("{e}"),
                );
            }
        };
        if let Err(e) = candidate.validate() {
            return self.reply(
                req,
                settings_status::REJECTED,
                current_value,
                &e.to_string(),
            );
        }
        if let Err(e) = try_build(&candidate) {
            return self.reply(req, settings_status::REJECTED, current_value, &e);
        }
        let effective = toml::Value::try_from(&candidate)
            .ok()
            .and_then(|t| lookup(&t, &path).and_then(as_number))
            .unwrap_or(v);
        self.settings = candidate.clone();
        self.changes += 1;
        let status = if coerced {
            settings_status::COERCED
        } else {
            settings_status::OK
        };
        let mut out = self.reply(req, status, effective, if coerced { "rounded" } else { "" });
        out.changed = Some(candidate);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set(key: &str, v: f64) -> SettingsRequest {
        SettingsRequest::new(settings_op::SET, key, v)
    }

    #[test]
    fn accepted_rejected_coerced() {
        let mut live = LiveSettings::new("observer", MethodSettings::default());
        let before = live.settings.clone();
        let lag0 = before.observer.kalman.smoother_lag_s;

        let ok = live.handle(&set("observer.kalman.smoother_lag_s", lag0 + 0.05), |_| {
            Ok(())
        });
        assert_eq!(ok.response.status, settings_status::OK);
        assert_eq!(ok.response.value, lag0 + 0.05);
        assert_eq!(live.settings.observer.kalman.smoother_lag_s, lag0 + 0.05);
        assert_eq!(live.changes, 1);

        // Rejected by the core's validation: nothing changes.
        let snapshot = live.settings.clone();
        let bad = live.handle(&set("observer.paper.lambda", -2.0), |_| Ok(()));
        assert_eq!(bad.response.status, settings_status::REJECTED);
        assert!(
            bad.response.message().contains("lambda"),
            "{}",
            bad.response.message()
        );
        assert!(bad.changed.is_none());
        assert_eq!(live.settings, snapshot);
        assert_eq!(bad.response.value, snapshot.observer.paper.lambda);

        // Rejected by the build: nothing changes.
        let refused = live.handle(&set("observer.paper.lambda", 0.99), |_| Err("no".into()));
        assert_eq!(refused.response.status, settings_status::REJECTED);
        assert_eq!(live.settings, snapshot);

        // Integers are rounded and say so.
        let c = live.handle(&set("observer.kalman.speed_grid_points", 12.4), |_| Ok(()));
        assert_eq!(c.response.status, settings_status::COERCED);
        assert_eq!(c.response.value, 12.0);
        assert_eq!(live.settings.observer.kalman.speed_grid_points, 12);

        for (key, status) in [
            ("classifier.spatial.block_m", settings_status::REJECTED),
            ("observer.kalman.nope", settings_status::UNKNOWN_KEY),
            ("observer.kalman.noise_floor", settings_status::REJECTED),
            ("observer", settings_status::REJECTED),
        ] {
            let r = live.handle(&set(key, 1.0), |_| Ok(()));
            assert_eq!(r.response.status, status, "{key}: {}", r.response.message());
        }
        let get = live.handle(
            &SettingsRequest::new(settings_op::GET, "observer.kalman.smoother_lag_s", 0.0),
            |_| Err("not called".into()),
        );
        assert_eq!(get.response.status, settings_status::OK);
        assert_eq!(get.response.value, lag0 + 0.05);
    }

    #[test]
    fn vehicle_owned_settings_are_not_live() {
        // What keeps the vehicle's road scale and the method's mode out of reach is that they
        // are not part of the settings tree at all (`#[serde(skip)]`, filled from the vehicle
        // file and the method name when a stage is built): a request for one is an unknown key.
        // (The `NOT_LIVE` leaf check above is a second line that no current setting reaches.)
        let mut live = LiveSettings::new("classifier", MethodSettings::default());
        let before = live.settings.clone();
        let tree = toml::Value::try_from(&before).unwrap();
        for key in [
            "classifier.paper.road_scale",
            "classifier.spatial.road_scale",
            "classifier.spatial.mode",
        ] {
            let path: Vec<&str> = key.split('.').collect();
            assert!(
                lookup(&tree, &path).is_none(),
                "{key} is in the settings tree"
            );
            let r = live.handle(&set(key, 0.5), |_| Ok(()));
            assert_eq!(
                r.response.status,
                settings_status::UNKNOWN_KEY,
                "{key}: {}",
                r.response.message()
            );
            assert!(r.changed.is_none(), "{key}");
        }
        assert_eq!(live.changes, 0);
        assert_eq!(live.settings, before);
        // A tunable neighbour in the same group goes through: the refusals above are about
        // those keys, not the group.
        let ok = live.handle(&set("classifier.paper.t_f_s", 1.5), |_| Ok(()));
        assert_eq!(
            ok.response.status,
            settings_status::OK,
            "{}",
            ok.response.message()
        );
    }
}
