//! Loading the vehicle file and the method-settings file, with `--set key=value` overrides.
//!
//! Both are TOML, parsed strictly (`deny_unknown_fields`) and validated at load, so a typo or an
//! out-of-range value is reported with the file, the line and the field before anything runs.

use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use roadprof_estimator::methods::MethodSettings;
use roadprof_estimator::vehicle::VehicleConfig;

/// Resolves `--vehicle NAME|FILE`: a preset name, or a path to a vehicle TOML.
pub fn load_vehicle(spec: &str) -> Result<VehicleConfig> {
    let path = Path::new(spec);
    let looks_like_file = path.exists() || spec.ends_with(".toml") || spec.contains('/');
    if !looks_like_file {
        return VehicleConfig::preset(spec)
            .map_err(|e| anyhow!("{e} (or give a vehicle TOML file)"));
    }
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read vehicle file {}", path.display()))?;
    let vehicle: VehicleConfig =
        toml::from_str(&text).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    vehicle
        .validate()
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    Ok(vehicle)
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
/// overrides (value parsed as TOML: numbers, booleans, strings, arrays), then validates.
pub fn load_settings(file: Option<&Path>, overrides: &[String]) -> Result<MethodSettings> {
    let mut table: toml::Table = match file {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read settings file {}", path.display()))?;
            text.parse()
                .map_err(|e| anyhow!("{}: {e}", path.display()))?
        }
        None => toml::Table::new(),
    };
    for item in overrides {
        let (key, value) = item.split_once('=').ok_or_else(|| {
            anyhow!("--set {item}: expected KEY=VALUE, e.g. observer.paper.lambda=0.999")
        })?;
        let value = parse_value(value.trim());
        let parts: Vec<&str> = key.trim().split('.').collect();
        if parts.iter().any(|p| p.is_empty()) {
            bail!("--set {item}: empty key segment");
        }
        let mut node = &mut table;
        for part in &parts[..parts.len() - 1] {
            let entry = node
                .entry(part.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            node = entry
                .as_table_mut()
                .ok_or_else(|| anyhow!("--set {item}: '{part}' is not a table"))?;
        }
        node.insert(parts[parts.len() - 1].to_string(), value);
    }
    let where_ = file.map_or_else(|| "--set".to_string(), |p| p.display().to_string());
    let settings: MethodSettings = toml::Value::Table(table)
        .try_into()
        .map_err(|e| anyhow!("{where_}: {e}"))?;
    settings.validate().map_err(|e| anyhow!("{where_}: {e}"))?;
    Ok(settings)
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
