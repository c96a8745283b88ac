//! The method-settings tree: the one place that walks, merges and validates it.
//!
//! Settings are a tree grouped by service, then by method, exactly as
//! [`MethodSettings`] serialises: `{"observer":{"paper":{"lambda":0.999}},
//! "classifier":{"spatial":{"max_average_m":15}}}`. A change is a *patch*: a tree of the same
//! shape holding only the fields that change. [`apply_patch`] is used by every writer of
//! settings — the command line's `--set`, the services' live settings, the gateway's
//! `PUT /api/v1/settings` — so they cannot disagree on what is valid:
//!
//! - every key is checked against the tree (an unknown one is named with the valid ones);
//! - with the running methods given, a key without the method level goes to the running
//!   method's group (`{"observer":{"lambda":0.999}}` is `observer.paper.lambda` when the
//!   observer runs `paper`, and an unknown field when it runs `kalman`);
//! - live ([`Scope::Live`]), only numbers and switches change; the parameters the services set
//!   from the vehicle or the method name ([`NOT_SETTINGS`]) are refused as such;
//! - every changed leaf is tried alone on a copy (its type from serde, its range from
//!   `validate()`), then all together (rules that relate fields); every failure is reported with
//!   its dotted path, and only a patch that passes everything gives new settings — the current
//!   ones are never touched.

use roadprof_estimator::EstimatorError;
use roadprof_estimator::methods::{ClassifierMethod, MethodSettings, ObserverMethod};
use serde::Serialize;
use serde_json::{Map, Value};

/// The services with settings, i.e. the top-level keys of the tree.
pub const SERVICES: [&str; 2] = ["observer", "classifier"];

/// Parameters the services set themselves, from the vehicle file (`road_scale`) or the method
/// name (`mode`: `spatial` or `welch`): not settings at all, and said so when asked for.
pub const NOT_SETTINGS: [&str; 2] = ["road_scale", "mode"];

/// One invalid field of a change.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct FieldError {
    /// Dotted path (`observer.paper.lambda`); empty when the change as a whole is wrong.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

impl FieldError {
    /// An error of `field`.
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> FieldError {
        FieldError {
            field: field.into(),
            message: message.into(),
        }
    }

    /// True when the field does not exist (as opposed to a bad value).
    pub fn is_unknown_field(&self) -> bool {
        self.message.starts_with("unknown field") || self.message.starts_with("unknown service")
    }
}

impl std::fmt::Display for FieldError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.field.is_empty() {
            f.write_str(&self.message)
        } else {
            write!(f, "{}: {}", self.field, self.message)
        }
    }
}

/// What a patch may change.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scope {
    /// Any field (settings files, `--set` before a run).
    Offline,
    /// Only numbers and switches (a running service's settings).
    Live,
}

/// The methods running, which decide where a key without the method level goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Running {
    /// The observer's method.
    pub observer: ObserverMethod,
    /// The classifier's method.
    pub classifier: ClassifierMethod,
}

impl Running {
    fn group_of(&self, service: &str) -> Option<(&'static str, &'static str)> {
        match service {
            "observer" => Some((self.observer.settings_group(), self.observer.name())),
            "classifier" => Some((self.classifier.settings_group(), self.classifier.name())),
            _ => None,
        }
    }
}

/// The settings as a tree.
pub fn to_tree(settings: &MethodSettings) -> Value {
    // Plain structs of numbers, bools, strings, arrays and unit enums: serialising cannot fail.
    serde_json::to_value(settings).unwrap_or(Value::Null)
}

/// Settings from a tree (strict: unknown fields are errors).
pub fn from_tree(tree: Value) -> Result<MethodSettings, String> {
    serde_json::from_value::<MethodSettings>(tree).map_err(|e| e.to_string())
}

/// The subtree of one service (`{"observer": {...}}`), e.g. to report what a service runs.
pub fn service_tree(settings: &MethodSettings, service: &str) -> Value {
    let mut map = Map::new();
    if let Some(v) = to_tree(settings).get(service) {
        map.insert(service.to_string(), v.clone());
    }
    Value::Object(map)
}

/// A patch setting the dotted `path` to `value`: `observer.paper.lambda`, `0.99` →
/// `{"observer":{"paper":{"lambda":0.99}}}`.
pub fn patch_at(path: &str, value: Value) -> Result<Value, FieldError> {
    let parts: Vec<&str> = path.trim().split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(FieldError::new(path, "empty key segment"));
    }
    Ok(parts.iter().rev().fold(value, |inner, key| {
        let mut map = Map::new();
        map.insert((*key).to_string(), inner);
        Value::Object(map)
    }))
}

/// Merges `patch` into `into`: objects key by key, anything else replaced.
pub fn merge(into: &mut Value, patch: Value) {
    match (into, patch) {
        (Value::Object(a), Value::Object(b)) => {
            for (k, v) in b {
                merge(a.entry(k).or_insert(Value::Null), v);
            }
        }
        (slot, v) => *slot = v,
    }
}

/// The patch that takes `from` to `to`: only the leaves that differ, grouped; `{}` when equal.
pub fn diff(from: &MethodSettings, to: &MethodSettings) -> Value {
    fn walk(a: &Value, b: &Value) -> Option<Value> {
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                let mut out = Map::new();
                for (k, vb) in y {
                    let changed = match x.get(k) {
                        Some(va) => walk(va, vb),
                        None => Some(vb.clone()),
                    };
                    if let Some(c) = changed {
                        out.insert(k.clone(), c);
                    }
                }
                (!out.is_empty()).then_some(Value::Object(out))
            }
            _ => (a != b).then(|| b.clone()),
        }
    }
    walk(&to_tree(from), &to_tree(to)).unwrap_or_else(|| Value::Object(Map::new()))
}

/// The top-level keys of a patch (the services it changes).
pub fn services_of(patch: &Value) -> Vec<&str> {
    patch
        .as_object()
        .map(|m| m.keys().map(String::as_str).collect())
        .unwrap_or_default()
}

/// A leaf of a change: its path in the tree and its new value.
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
            (None, _) if NOT_SETTINGS.contains(&key.as_str()) => {
                errors.push(FieldError::new(
                    dotted(path),
                    "unknown field: not a setting, it is set from the vehicle file (road_scale) or the method name (mode)",
                ));
            }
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

/// Applies the patch to `current`: the new complete settings, or every invalid field.
/// `running` enables the shorthand without the method level; `scope` says what may change.
pub fn apply_patch(
    current: &MethodSettings,
    patch: &Value,
    running: Option<Running>,
    scope: Scope,
) -> Result<MethodSettings, Vec<FieldError>> {
    let Value::Object(top) = patch else {
        return Err(vec![FieldError::new(
            "",
            "expected a JSON object grouped by service: {\"observer\": {...}, \"classifier\": {...}}",
        )]);
    };
    let base = to_tree(current);
    let Value::Object(base_map) = &base else {
        return Err(vec![FieldError::new(
            "",
            "internal: settings not an object",
        )]);
    };
    let mut errors = Vec::new();
    let mut changes: Vec<Leaf> = Vec::new();
    for (service, body) in top {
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
        // Shorthand keys (not a group name) go to the running method's group.
        let (grouped, short): (Map<String, Value>, Map<String, Value>) = body
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .partition(|(k, _)| groups.contains_key(k) || running.is_none());
        let mut path = vec![service.clone()];
        leaves(&mut path, &grouped, groups, &mut changes, &mut errors);
        if short.is_empty() {
            continue;
        }
        let Some((group, method)) = running.and_then(|r| r.group_of(service)) else {
            continue;
        };
        match groups.get(group) {
            Some(Value::Object(fields)) => {
                let mut path = vec![service.clone(), group.to_string()];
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
                        format!("the running {service} `{method}` has no settings"),
                    ));
                }
            }
        }
    }
    if scope == Scope::Live {
        // A running stage takes new numbers and switches; enumerations and pairs change what
        // it is (set them in the methods file).
        changes.retain(|(path, _)| {
            let current = path.iter().try_fold(&base, |node, key| node.get(key));
            let live = matches!(current, Some(Value::Number(_) | Value::Bool(_)));
            if !live {
                errors.push(FieldError::new(
                    dotted(path),
                    "not a number or switch: not live-tunable (set it in the methods file)",
                ));
            }
            live
        });
    }
    // Each change alone: its own type and range errors.
    for (path, value) in &changes {
        let mut tree = base.clone();
        set(&mut tree, path, value.clone());
        match from_tree(tree) {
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
    let merged = from_tree(tree).map_err(|e| vec![FieldError::new("", e)])?;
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
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use serde_json::json;

    fn running(observer: &str, classifier: &str) -> Option<Running> {
        Some(Running {
            observer: observer.parse().unwrap(),
            classifier: classifier.parse().unwrap(),
        })
    }

    fn live(r: Option<Running>, patch: Value) -> Result<MethodSettings, Vec<FieldError>> {
        apply_patch(&MethodSettings::default(), &patch, r, Scope::Live)
    }

    fn fields(errors: &[FieldError]) -> Vec<&str> {
        let mut f: Vec<&str> = errors.iter().map(|e| e.field.as_str()).collect();
        f.sort();
        f
    }

    #[test]
    fn defaults_round_trip_through_the_tree() {
        // A non-finite default would not survive JSON.
        let s = MethodSettings::default();
        assert_eq!(from_tree(to_tree(&s)).unwrap(), s);
    }

    #[test]
    fn full_path_change_applies_only_that_field() {
        let out = live(
            running("kalman", "spatial"),
            json!({"observer": {"paper": {"lambda": 0.995}}, "classifier": {"spatial": {"max_average_m": 20}}}),
        )
        .unwrap();
        let mut expected = MethodSettings::default();
        expected.observer.paper.lambda = 0.995;
        expected.classifier.spatial.max_average_m = 20.0;
        assert_eq!(out, expected);
        // Without running methods (a service, the command line) the full path is required.
        let e = live(None, json!({"observer": {"lambda": 0.999}})).unwrap_err();
        assert_eq!(fields(&e), ["observer.lambda"]);
        assert!(e[0].is_unknown_field(), "{e:?}");
    }

    #[test]
    fn shorthand_goes_to_the_running_method() {
        let out = live(
            running("paper", "welch"),
            json!({"observer": {"lambda": 0.999}, "classifier": {"welch_window_m": 12}}),
        )
        .unwrap();
        assert_eq!(out.observer.paper.lambda, 0.999);
        assert_eq!(out.classifier.spatial.welch_window_m, 12.0);
        let e = live(
            running("kalman", "spatial"),
            json!({"observer": {"lambda": 0.999}}),
        )
        .unwrap_err();
        assert_eq!(fields(&e), ["observer.kalman.lambda"]);
        assert!(e[0].message.contains("`kalman`"), "{e:?}");
    }

    #[test]
    fn every_invalid_field_is_named() {
        let e = live(
            running("paper", "spatial"),
            json!({
                "observer": {"lambda": -3, "paper": {"n_q": 2.5}, "kalman": {"settle_s": "long"}},
                "classifier": {"spatial": {"block_m": 0, "colour": "red"}},
                "gps": {}
            }),
        )
        .unwrap_err();
        assert_eq!(
            fields(&e),
            [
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
            assert!(live(running("kalman", "spatial"), bad).is_err());
        }
        let e = live(
            running("kalman", "spatial"),
            json!({"observer": {"kalman": 1}}),
        )
        .unwrap_err();
        assert_eq!(fields(&e), ["observer.kalman"]);
    }

    #[test]
    fn cross_field_rule_checked_on_the_whole() {
        // Each end of the speed table is fine alone against the defaults (0.5..80 m/s), but a
        // maximum below the minimum is not.
        let r = running("kalman", "spatial");
        live(r, json!({"observer": {"min_speed_mps": 8}})).unwrap();
        live(r, json!({"observer": {"max_speed_mps": 7.9}})).unwrap();
        let e = live(
            r,
            json!({"observer": {"min_speed_mps": 8, "max_speed_mps": 7.9}}),
        )
        .unwrap_err();
        assert_eq!(fields(&e), ["observer.kalman.max_speed_mps"]);
    }

    #[test]
    fn live_changes_only_numbers_and_switches_offline_anything() {
        let patch = json!({
            "observer": {"paper": {"gain_law": "scalar_bounded"}},
            "classifier": {"spatial": {"band_cycles_per_m": [0.3, 2.0]}}
        });
        let e = live(running("paper", "spatial"), patch.clone()).unwrap_err();
        assert_eq!(
            fields(&e),
            [
                "classifier.spatial.band_cycles_per_m",
                "observer.paper.gain_law"
            ]
        );
        assert!(
            e.iter().all(|x| x.message.contains("not live-tunable")),
            "{e:?}"
        );
        let offline =
            apply_patch(&MethodSettings::default(), &patch, None, Scope::Offline).unwrap();
        assert_eq!(offline.classifier.spatial.band_cycles_per_m, (0.3, 2.0));
        live(
            running("paper", "paper"),
            json!({"classifier": {"remove_mean": false}}),
        )
        .unwrap();
    }

    #[test]
    fn what_the_vehicle_or_the_method_name_sets_is_refused_as_such() {
        for scope in [Scope::Live, Scope::Offline] {
            let e = apply_patch(
                &MethodSettings::default(),
                &json!({"classifier": {"spatial": {"road_scale": 0.2, "mode": "welch"}, "paper": {"road_scale": 0.2}}}),
                None,
                scope,
            )
            .unwrap_err();
            assert_eq!(
                fields(&e),
                [
                    "classifier.paper.road_scale",
                    "classifier.spatial.mode",
                    "classifier.spatial.road_scale"
                ]
            );
            for x in &e {
                assert!(x.is_unknown_field(), "{x:?}");
                assert!(x.message.contains("vehicle file"), "{x:?}");
            }
        }
    }

    #[test]
    fn diff_patch_and_merge_agree() {
        let a = MethodSettings::default();
        let mut b = a.clone();
        b.observer.kalman.smoother_lag_s += 0.01;
        b.classifier.paper.min_speed_mps += 1.0;
        let d = diff(&a, &b);
        let mut changed = services_of(&d);
        changed.sort();
        assert_eq!(changed, ["classifier", "observer"]);
        assert_eq!(apply_patch(&a, &d, None, Scope::Live).unwrap(), b);
        assert_eq!(diff(&a, &a), json!({}));
        let mut p = patch_at("observer.kalman.smoother_lag_s", json!(0.2)).unwrap();
        merge(
            &mut p,
            patch_at("observer.kalman.settle_s", json!(3.0)).unwrap(),
        );
        assert_eq!(
            p,
            json!({"observer": {"kalman": {"smoother_lag_s": 0.2, "settle_s": 3.0}}})
        );
        assert!(patch_at("observer..x", json!(1)).is_err());
        assert_eq!(services_of(&service_tree(&a, "observer")), ["observer"]);
    }
}
