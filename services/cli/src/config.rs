//! Loading the vehicle file and the method-settings file, with `--set key=value` overrides.
//!
//! Both are TOML, parsed strictly (`deny_unknown_fields`) and validated at load, so a typo or an
//! out-of-range value is reported with the file, the line and the field before anything runs.

use std::path::Path;

use anyhow::{Context, Result, anyhow};
use roadprof_estimator::methods::MethodSettings;
use roadprof_estimator::vehicle::VehicleConfig;
use roadprof_service::settings_tree::{self, Scope};

/// Resolves `--vehicle NAME|FILE`: a preset name, or a path to a vehicle TOML (the services'
/// rule, so offline and live runs build the same vehicle).
pub fn load_vehicle(spec: &str) -> Result<VehicleConfig> {
    roadprof_service::config::load_vehicle(spec).map_err(|e| anyhow!("--vehicle {spec}: {e}"))
}

/// Writes a vehicle TOML with a short header explaining where it came from.
pub fn save_vehicle(path: &Path, vehicle: &VehicleConfig, header: &str) -> Result<()> {
    let body = toml::to_string(vehicle).context("cannot encode the vehicle as TOML")?;
    let mut text = String::new();
    for line in header.lines() {
        text.push_str("# ");
        text.push_str(line);
        text.push('\n');
    }
    text.push('\n');
    text.push_str(&body);
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

/// Loads method settings from an optional TOML file, then applies `--set a.b.c=value`
/// overrides (value parsed as TOML: numbers, booleans, strings, arrays) as one change through
/// the settings tree (the services' and the gateway's validation), naming every bad field.
pub fn load_settings(file: Option<&Path>, overrides: &[String]) -> Result<MethodSettings> {
    load_settings_adjusted(file, |_| {}, overrides)
}

/// [`load_settings`] with `adjust` applied to the file's settings (or the defaults) before the
/// overrides, so that `--set` still wins over what a flag such as `--smooth` sets.
pub fn load_settings_adjusted(
    file: Option<&Path>,
    adjust: impl FnOnce(&mut MethodSettings),
    overrides: &[String],
) -> Result<MethodSettings> {
    let mut base: MethodSettings = match file {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read settings file {}", path.display()))?;
            let settings: MethodSettings =
                toml::from_str(&text).map_err(|e| anyhow!("{}: {e}", path.display()))?;
            settings
                .validate()
                .map_err(|e| anyhow!("{}: {e}", path.display()))?;
            settings
        }
        None => MethodSettings::default(),
    };
    adjust(&mut base);
    let mut patch = serde_json::Value::Object(serde_json::Map::new());
    for item in overrides {
        let (key, value) = item.split_once('=').ok_or_else(|| {
            anyhow!("--set {item}: expected KEY=VALUE, e.g. observer.paper.lambda=0.999")
        })?;
        let value = serde_json::to_value(parse_value(value.trim()))
            .map_err(|e| anyhow!("--set {item}: {e}"))?;
        let one = settings_tree::patch_at(key, value).map_err(|e| anyhow!("--set {item}: {e}"))?;
        settings_tree::merge(&mut patch, one);
    }
    settings_tree::apply_patch(&base, &patch, None, Scope::Offline).map_err(|errors| {
        let all: Vec<String> = errors.iter().map(|e| format!("--set {e}")).collect();
        anyhow!("{}", all.join("\n"))
    })
}

fn parse_value(text: &str) -> toml::Value {
    // Parse as a TOML value by wrapping it in a one-key document; a bare word is a string.
    format!("v = {text}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(text.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrides_are_applied_and_bad_ones_named() {
        let s = load_settings(None, &["observer.paper.lambda=0.995".into()]).unwrap();
        assert!((s.observer.paper.lambda - 0.995).abs() < 1e-12);
        let err = load_settings(None, &["observer.paper.lambda=-3".into()])
            .unwrap_err()
            .to_string();
        assert!(err.contains("lambda"), "{err}");
        let err = load_settings(None, &["observer.paper.no_such_knob=1".into()])
            .unwrap_err()
            .to_string();
        assert!(err.contains("no_such_knob"), "{err}");
        for bad in [
            "classifier.spatial.min_observer_share=2",
            "classifier.spatial.max_noise_ratio=-1",
        ] {
            let err = load_settings(None, &[bad.into()]).unwrap_err().to_string();
            let field = bad.split(['.', '=']).nth(2).unwrap_or_default();
            assert!(err.contains(field), "{bad}: {err}");
        }
        // Several overrides are one change: every bad one is named, cross-field rules hold.
        let err = load_settings(
            None,
            &[
                "observer.paper.lambda=-3".into(),
                "classifier.spatial.colour=red".into(),
            ],
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("--set observer.paper.lambda:")
                && err.contains("--set classifier.spatial.colour:"),
            "{err}"
        );
        let s = load_settings(
            None,
            &[
                "classifier.spatial.band_cycles_per_m=[0.3, 2.0]".into(),
                "observer.paper.gain_law=scalar_bounded".into(),
            ],
        )
        .unwrap();
        assert_eq!(s.classifier.spatial.band_cycles_per_m, (0.3, 2.0));
    }

    #[test]
    fn documented_defaults_file_is_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/methods.toml");
        let loaded = load_settings(Some(&path), &[]).unwrap();
        assert_eq!(loaded, MethodSettings::default());
    }

    #[test]
    fn unknown_vehicle_lists_presets() {
        let err = load_vehicle("tractor").unwrap_err().to_string();
        assert!(err.contains("sedan, suv, compact, inove"), "{err}");
    }
}
