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
//! Validation is `roadprof_service::settings_tree` — the services run the same code on the same
//! change: every changed leaf is tried alone on a copy of the effective settings (type errors
//! from serde, range errors from `validate()`), then all together (cross-field rules), and each
//! failure is reported with its dotted path; only a change that passes everything is forwarded,
//! as one request per service, so a rejected change alters nothing.

use roadprof_estimator::methods::MethodSettings;
use roadprof_service::settings_tree::{self, Running, Scope};
use serde_json::Value;

pub use roadprof_service::settings_tree::{FieldError, SERVICES};

use crate::model::EffectiveSettings;

/// The `GET /api/v1/settings` body.
pub fn settings_json(effective: &EffectiveSettings) -> Value {
    let mut v = settings_tree::to_tree(&effective.settings);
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

/// Applies a partial change to the effective settings: the new complete settings, or every
/// invalid field. `current` is unchanged either way.
pub fn apply_patch(
    current: &EffectiveSettings,
    patch: &Value,
) -> Result<MethodSettings, Vec<FieldError>> {
    let mut patch = patch.clone();
    let mut errors = Vec::new();
    if let Value::Object(map) = &mut patch
        && map.remove("active").is_some()
    {
        errors.push(FieldError::new(
            "active",
            "the methods are boot configuration (roadprof up --observer/--classifier), not a live setting",
        ));
    }
    let running = Running {
        observer: current.observer_method,
        classifier: current.classifier_method,
    };
    match settings_tree::apply_patch(&current.settings, &patch, Some(running), Scope::Live) {
        Ok(s) if errors.is_empty() => Ok(s),
        Ok(_) => Err(errors),
        Err(mut more) => {
            errors.append(&mut more);
            Err(errors)
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use serde_json::json;

    fn effective(observer: &str, classifier: &str) -> EffectiveSettings {
        EffectiveSettings {
            observer_method: observer.parse().unwrap(),
            classifier_method: classifier.parse().unwrap(),
            settings: MethodSettings::default(),
        }
    }

    fn fields(errors: &[FieldError]) -> Vec<&str> {
        let mut f: Vec<&str> = errors.iter().map(|e| e.field.as_str()).collect();
        f.sort();
        f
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
        let e = apply_patch(
            &effective("kalman", "spatial"),
            &json!({"observer": {"lambda": 0.999}}),
        )
        .unwrap_err();
        assert_eq!(fields(&e), ["observer.kalman.lambda"]);
    }

    #[test]
    fn the_methods_are_not_live_and_every_bad_field_is_named() {
        let e = apply_patch(
            &effective("paper", "spatial"),
            &json!({
                "observer": {"lambda": -3},
                "classifier": {"spatial": {"colour": "red"}},
                "active": {"observer": "kalman"}
            }),
        )
        .unwrap_err();
        assert_eq!(
            fields(&e),
            [
                "active",
                "classifier.spatial.colour",
                "observer.paper.lambda"
            ]
        );
        // `active` alone is refused too.
        let e = apply_patch(
            &effective("paper", "spatial"),
            &json!({"active": {"observer": "kalman"}}),
        )
        .unwrap_err();
        assert_eq!(fields(&e), ["active"]);
    }

    #[test]
    fn get_body_has_active_methods() {
        let v = settings_json(&effective("kalman", "spatial"));
        assert_eq!(v["active"]["observer"], "kalman");
        assert_eq!(v["active"]["classifier"], "spatial");
        assert_eq!(v["observer"]["paper"]["lambda"], 1.0);
    }
}
