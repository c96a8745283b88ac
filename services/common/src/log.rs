//! Minimal logging to standard error: `roadprof-<service>[pid]: level: message`.
//!
//! The services log a handful of lines (start, settings changes, faults), never per sample, so
//! a logging framework would cost build time without buying anything; systemd's journal adds
//! timestamps.

use std::sync::OnceLock;

static NAME: OnceLock<String> = OnceLock::new();

/// Sets the name printed before every line (once per process).
pub fn init(name: &str) {
    let _ = NAME.set(name.to_string());
}

fn line(level: &str, msg: &str) {
    let name = NAME.get().map_or("roadprof", String::as_str);
    eprintln!("{name}[{}]: {level}{msg}", std::process::id());
}

/// An informational line.
pub fn info(msg: &str) {
    line("", msg);
}

/// A warning.
pub fn warn(msg: &str) {
    line("warning: ", msg);
}

/// An error.
pub fn error(msg: &str) {
    line("error: ", msg);
}
