//! Live settings over HTTP: the JSON shape, partial changes, and validation that names every bad
//! field.
//!
//! The JSON is grouped by service, then by method, exactly as
//! [`MethodSettings`] serialises (the same types and
//! `validate()` the services use, so gateway and services cannot disagree on what is valid):
//! `{"observer":{"paper":{"lambda":0.999}},"classifier":{"spatial":{"max_average_m":15}}}`.
//! A shorthand without the method level applies to the method the service runs:
//! `{"observer":{"lambda":0.999}}` changes `observer.paper.lambda` when the observer runs
//! `paper`, and is an unknown field when it runs `kalman`. A `PUT` is a partial change: only the
//! fields given change. `GET` adds `"active": {"observer": …, "classifier": …}`, the methods
//! running (boot configuration, not changeable live).
//!
//! Validation (miniconf's validate-into-scratch): every changed leaf is tried alone on a copy of
//! the effective settings (type errors from serde, range errors from `validate()`), then all
//! together (cross-field rules), and each failure is reported with its dotted path; only a
//! change that passes everything is forwarded, so a rejected change alters nothing.

use roadprof_estimator::error::EstimatorError;
use roadprof_estimator::methods::MethodSettings;
use serde::Serialize;
use serde_json::{Map, Value};

use crate::model::EffectiveSettings;

/// The services with live settings.
pub const SERVICES: [&str; 2] = ["observer", "classifier"];

/// One invalid field of a settings change.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct FieldError {
    /// Dotted path (`observer.paper.lambda`).
    pub field: String,
    /// What is wrong.
    pub message: String,
}

impl FieldError {
    fn new(field: impl Into<String>, message: impl Into<String>) -> FieldError {
        FieldError {
            field: field.into(),
            message: message.into(),
        }
    }
}

/// The settings group a method reads (`welch` is a mode of the spatial classifier).
pub fn group_of(service: &str, method: &str) -> Option<&'static str> {
    match (service, method) {
        ("observer", "kalman") => Some("kalman"),
        ("observer", "paper") => Some("paper"),
        ("classifier", "spatial" | "welch") => Some("spatial"),
        ("classifier", "paper") => Some("paper"),
        _ => None,
    }
}

fn to_value(settings: &MethodSettings) -> Value {
    // Plain structs of numbers, bools and unit enums: serialising cannot fail.
    serde_json::to_value(settings).unwrap_or(Value::Null)
}

/// The `GET /api/v1/settings` body.
pub fn settings_json(effective: &EffectiveSettings) -> Value {
    let mut v = to_value(&effective.settings);
    if let Value::Object(map) = &mut v {
        map.insert(
            "active".to_string(),
            serde_json::json!({
                "observer": effective.observer_method,
                "classifier": effective.classifier_method,
            }),
        );
    }
    v
}

/// A leaf of the change: its path in the settings tree and its new value.
type Leaf = (Vec<String>, Value);

fn dotted(path: &[String]) -> String {
    path.join(".")
}

/// Collects the leaves of `patch` under `path`, checking every key against `current`.
fn leaves(
    path: &mut Vec<String>,
    patch: &Map<String, Value>,
    current: &Map<String, Value>,
    out: &mut Vec<Leaf>,
    errors: &mut Vec<FieldError>,
) {
    for (key, value) in patch {
        path.push(key.clone());
        match (current.get(key), value) {
            (None, _) => {
                let known: Vec<&str> = current.keys().map(String::as_str).collect();
                errors.push(FieldError::new(
                    dotted(path),
                    format!("unknown field; expected one of: {}", known.join(", ")),
                ));
            }
            (Some(Value::Object(cur)), Value::Object(sub)) => {
                leaves(path, sub, cur, out, errors);
            }
            (Some(Value::Object(_)), _) => {
                errors.push(FieldError::new(dotted(path), "expected an object"));
            }
            (Some(_), v) => out.push((path.clone(), v.clone())),
        }
        path.pop();
    }
}

fn set(tree: &mut Value, path: &[String], value: Value) {
    let mut node = tree;
    for key in path {
        node = match node {
            Value::Object(map) => map.entry(key.clone()).or_insert(Value::Null),
            _ => return,
        };
    }
    *node = value;
}

/// The bad parameter's name in a validation error, if it names one.
fn named_field(e: &EstimatorError) -> Option<&str> {
    match e {
        EstimatorError::OutOfRange { name, .. } => Some(name),
        _ => None,
    }
}

fn decode(tree: Value) -> Result<MethodSettings, String> {
    serde_json::from_value::<MethodSettings>(tree).map_err(|e| e.to_string())
}

/// Applies a partial change to the effective settings: the new complete settings, or every
/// invalid field. `current` is unchanged either way.
pub fn apply_patch(
    current: &EffectiveSettings,
    patch: &Value,
) -> Result<MethodSettings, Vec<FieldError>> {
    let Value::Object(top) = patch else {
        return Err(vec![FieldError::new(
            "",
            "expected a JSON object grouped by service: {\"observer\": {...}, \"classifier\": {...}}",
        )]);
    };
    let base = to_value(&current.settings);
    let Value::Object(base_map) = &base else {
        return Err(vec![FieldError::new(
            "",
            "internal: settings not an object",
        )]);
    };
    let mut errors = Vec::new();
    let mut changes: Vec<Leaf> = Vec::new();
    for (service, body) in top {
        if service == "active" {
            errors.push(FieldError::new(
                "active",
                "the methods are boot configuration (roadprof up --observer/--classifier), not a live setting",
            ));
            continue;
        }
        let Some(Value::Object(groups)) = base_map.get(service) else {
            errors.push(FieldError::new(
                service.clone(),
                format!("unknown service; expected one of: {}", SERVICES.join(", ")),
            ));
            continue;
        };
        let Value::Object(body) = body else {
            errors.push(FieldError::new(service.clone(), "expected an object"));
            continue;
        };
        let method = if service == "observer" {
            &current.observer_method
        } else {
            &current.classifier_method
        };
        // Shorthand keys (not a group name) go to the running method's group.
        let (grouped, short): (Map<String, Value>, Map<String, Value>) = body
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .partition(|(k, _)| groups.contains_key(k));
        let mut path = vec![service.clone()];
        leaves(&mut path, &grouped, groups, &mut changes, &mut errors);
        if short.is_empty() {
            continue;
        }
        match group_of(service, method).and_then(|g| groups.get(g).map(|v| (g, v))) {
            Some((g, Value::Object(fields))) => {
                let mut path = vec![service.clone(), g.to_string()];
                let mut short_errors = Vec::new();
                leaves(&mut path, &short, fields, &mut changes, &mut short_errors);
                for mut e in short_errors {
                    if e.message.starts_with("unknown field") {
                        e.message = format!(
                            "unknown field of the running {service} `{method}`; {}",
                            e.message.trim_start_matches("unknown field; ")
                        );
                    }
                    errors.push(e);
                }
            }
            _ => {
                for k in short.keys() {
                    errors.push(FieldError::new(
                        format!("{service}.{k}"),
                        format!("the running {service} `{method}` has no live settings"),
                    ));
                }
            }
        }
    }
    // Only numbers and switches are live (the services' path-addressed protocol carries an
    // f64); a few leaves are set from the vehicle or the method name.
    changes.retain(|(path, _)| {
        let current = path.iter().try_fold(&base, |node, key| node.get(key));
        let leaf = path.last().map_or("", String::as_str);
        let why = if crate::ipc_input::NOT_LIVE.contains(&leaf) {
            Some("set from the vehicle or the method name; not live-tunable")
        } else if !matches!(current, Some(Value::Number(_) | Value::Bool(_))) {
            Some("not a number or switch: not live-tunable (set it in the methods file)")
        } else {
            None
        };
        if let Some(why) = why {
            errors.push(FieldError::new(dotted(path), why));
        }
        why.is_none()
    });
    // Each change alone: its own type and range errors.
    for (path, value) in &changes {
        let mut tree = base.clone();
        set(&mut tree, path, value.clone());
        match decode(tree) {
            Err(e) => errors.push(FieldError::new(dotted(path), e)),
            Ok(s) => {
                if let Err(e) = s.validate() {
                    errors.push(FieldError::new(dotted(path), e.to_string()));
                }
            }
        }
    }
    if !errors.is_empty() {
        return Err(errors);
    }
    // All together: rules that relate fields (a band's ends, min below max).
    let mut tree = base.clone();
    for (path, value) in changes.iter().cloned() {
        set(&mut tree, &path, value);
    }
    let merged = decode(tree).map_err(|e| vec![FieldError::new("", e)])?;
    if let Err(e) = merged.validate() {
        let field = named_field(&e)
            .and_then(|n| {
                changes
                    .iter()
                    .find(|(p, _)| p.last().is_some_and(|l| l == n))
            })
            .map_or_else(String::new, |(p, _)| dotted(p));
        return Err(vec![FieldError::new(field, e.to_string())]);
    }
    Ok(merged)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn effective(observer: &str, classifier: &str) -> EffectiveSettings {
        EffectiveSettings {
            observer_method: observer.into(),
            classifier_method: classifier.into(),
            settings: MethodSettings::default(),
        }
    }

    fn fields(errors: &[FieldError]) -> Vec<&str> {
        errors.iter().map(|e| e.field.as_str()).collect()
    }

    #[test]
    fn defaults_round_trip_through_json() {
        // The JSON tree the patch works on must decode back to the same settings (a non-finite
        // default would not survive JSON).
        let s = MethodSettings::default();
        assert_eq!(decode(to_value(&s)).unwrap(), s);
    }

    #[test]
    fn full_path_change_applies_only_that_field() {
        let cur = effective("kalman", "spatial");
        let out = apply_patch(
            &cur,
            &json!({"observer": {"paper": {"lambda": 0.995}}, "classifier": {"spatial": {"max_average_m": 20}}}),
        )
        .unwrap();
        let mut expected = MethodSettings::default();
        expected.observer.paper.lambda = 0.995;
        expected.classifier.spatial.max_average_m = 20.0;
        assert_eq!(out, expected);
    }

    #[test]
    fn shorthand_goes_to_the_running_method() {
        let out = apply_patch(
            &effective("paper", "welch"),
            &json!({"observer": {"lambda": 0.999}, "classifier": {"welch_window_m": 12}}),
        )
        .unwrap();
        assert_eq!(out.observer.paper.lambda, 0.999);
        assert_eq!(out.classifier.spatial.welch_window_m, 12.0);
        // The Kalman observer has no lambda.
        let e = apply_patch(
            &effective("kalman", "spatial"),
            &json!({"observer": {"lambda": 0.999}}),
        )
        .unwrap_err();
        assert_eq!(fields(&e), ["observer.kalman.lambda"]);
        assert!(e[0].message.contains("`kalman`"), "{e:?}");
    }

    #[test]
    fn every_invalid_field_is_named() {
        let e = apply_patch(
            &effective("paper", "spatial"),
            &json!({
                "observer": {"lambda": -3, "paper": {"n_q": 2.5}, "kalman": {"settle_s": "long"}},
                "classifier": {"spatial": {"block_m": 0, "colour": "red"}},
                "gps": {},
                "active": {"observer": "kalman"}
            }),
        )
        .unwrap_err();
        let mut f = fields(&e);
        f.sort();
        assert_eq!(
            f,
            [
                "active",
                "classifier.spatial.block_m",
                "classifier.spatial.colour",
                "gps",
                "observer.kalman.settle_s",
                "observer.paper.lambda",
                "observer.paper.n_q",
            ]
        );
        let lambda = e
            .iter()
            .find(|x| x.field == "observer.paper.lambda")
            .unwrap();
        assert!(lambda.message.contains("lambda = -3"), "{lambda:?}");
    }

    #[test]
    fn not_an_object() {
        for bad in [json!([1]), json!("x"), json!({"observer": 3})] {
            assert!(apply_patch(&effective("kalman", "spatial"), &bad).is_err());
        }
        let e = apply_patch(
            &effective("kalman", "spatial"),
            &json!({"observer": {"kalman": 1}}),
        )
        .unwrap_err();
        assert_eq!(fields(&e), ["observer.kalman"]);
    }

    #[test]
    fn cross_field_rule_checked_on_the_whole() {
        // Each end of the speed table is fine alone against the defaults (0.5..80 m/s), but a
        // maximum below the minimum is not.
        let cur = effective("kalman", "spatial");
        apply_patch(&cur, &json!({"observer": {"min_speed_mps": 8}})).unwrap();
        apply_patch(&cur, &json!({"observer": {"max_speed_mps": 7.9}})).unwrap();
        let e = apply_patch(
            &cur,
            &json!({"observer": {"min_speed_mps": 8, "max_speed_mps": 7.9}}),
        )
        .unwrap_err();
        assert_eq!(fields(&e), ["observer.kalman.max_speed_mps"]);
    }

    #[test]
    fn only_numbers_and_switches_are_live() {
        let e = apply_patch(
            &effective("paper", "spatial"),
            &json!({
                "observer": {"paper": {"gain_law": "scalar"}},
                "classifier": {"spatial": {"road_scale": 0.2, "band_cycles_per_m": [0.3, 2.0], "mode": "welch"}}
            }),
        )
        .unwrap_err();
        let mut f = fields(&e);
        f.sort();
        assert_eq!(
            f,
            [
                "classifier.spatial.band_cycles_per_m",
                "classifier.spatial.mode",
                "classifier.spatial.road_scale",
                "observer.paper.gain_law",
            ]
        );
        apply_patch(
            &effective("paper", "paper"),
            &json!({"classifier": {"remove_mean": false}}),
        )
        .unwrap();
    }

    #[test]
    fn get_body_has_active_methods() {
        let v = settings_json(&effective("kalman", "spatial"));
        assert_eq!(v["active"]["observer"], "kalman");
        assert_eq!(v["active"]["classifier"], "spatial");
        assert_eq!(v["observer"]["paper"]["lambda"], 1.0);
    }
}
