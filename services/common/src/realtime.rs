//! Real-time options of the sample-path services (acquisition, observer, classifier) on a
//! vehicle computer: `[realtime]` in the boot config, or `--rt-priority`, `--cpus`,
//! `--lock-memory`.
//!
//! Each option is used when the system permits it (root, or `CAP_SYS_NICE` for the scheduler
//! and `CAP_IPC_LOCK` or a large enough `RLIMIT_MEMLOCK` for memory locking, as a systemd unit
//! grants with `AmbientCapabilities=`/`LimitMEMLOCK=`); when it does not, the service says so
//! in one log line and runs on with the normal scheduler. Nothing here is needed for
//! correctness, only for latency under load.

use iceoryx2_bb_posix::memory_lock::{LockMode, MemoryLock};
use iceoryx2_bb_posix::process::Process;
use iceoryx2_bb_posix::scheduler::Scheduler;
use iceoryx2_bb_posix::thread::{ThreadHandle, ThreadProperties};
use serde::{Deserialize, Serialize};

use crate::config::ConfigError;

/// Highest SCHED_FIFO priority on Linux.
pub const MAX_FIFO_PRIORITY: u8 = 99;

/// `[realtime]`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority of the sample-path services, 1–99; 0 = the normal scheduler.
    pub priority: u8,
    /// CPU cores the sample-path services may run on (empty = any).
    pub cpus: Vec<usize>,
    /// Lock the process's memory (current and future pages) against paging.
    pub lock_memory: bool,
    /// The observer and classifier poll their input in a spin loop instead of sleeping until
    /// a sample wakes them: no wake-up latency, but each keeps a core busy all the time (for a
    /// vehicle computer with a core to spare per service, with `cpus`). Default off.
    pub busy_poll: bool,
}

impl RealtimeConfig {
    /// Checks the ranges (the cores against this machine's count).
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.priority > MAX_FIFO_PRIORITY {
            return Err(ConfigError::Invalid {
                key: "realtime.priority".into(),
                message: format!(
                    "{}: expected 0 (normal scheduling) or a SCHED_FIFO priority 1-{MAX_FIFO_PRIORITY}",
                    self.priority
                ),
            });
        }
        let cores = std::thread::available_parallelism().map_or(usize::MAX, usize::from);
        if let Some(bad) = self.cpus.iter().find(|c| **c >= cores.max(1)) {
            return Err(ConfigError::Invalid {
                key: "realtime.cpus".into(),
                message: format!("core {bad}: this machine has cores 0-{}", cores - 1),
            });
        }
        Ok(())
    }

    /// True when any option is set.
    pub fn is_set(&self) -> bool {
        self.priority > 0 || !self.cpus.is_empty() || self.lock_memory || self.busy_poll
    }

    /// Applies the options to the calling process (scheduler, memory) and thread (affinity);
    /// returns one line per option saying what was done or why it was not.
    pub fn apply(&self) -> Vec<String> {
        let mut lines = Vec::new();
        if self.priority > 0 {
            lines.push(match set_fifo(self.priority) {
                Ok(()) => format!("real time: SCHED_FIFO priority {}", self.priority),
                Err(why) => format!(
                    "real time: SCHED_FIFO priority {} not set ({why}); normal scheduling",
                    self.priority
                ),
            });
        }
        if !self.cpus.is_empty() {
            let list = self
                .cpus
                .iter()
                .map(|c| c.to_string())
                .collect::<Vec<_>>()
                .join(",");
            lines.push(match ThreadHandle::from_self().set_affinity(&self.cpus) {
                Ok(()) => format!("real time: pinned to cores {list}"),
                Err(e) => format!("real time: not pinned to cores {list} ({e:?}); any core"),
            });
        }
        if self.lock_memory {
            let mode = LockMode::LockAllPagesThatBecomeMapped;
            let locked = MemoryLock::lock_all(LockMode::LockAllPagesCurrentlyMapped)
                .and_then(|()| MemoryLock::lock_all(mode));
            lines.push(match locked {
                Ok(()) => "real time: memory locked".to_string(),
                Err(e) => format!("real time: memory not locked ({e:?}); pages may be swapped"),
            });
        }
        lines
    }
}

/// Switches the process to SCHED_FIFO at `priority` (1–99), checked by reading it back.
fn set_fifo(priority: u8) -> Result<(), String> {
    let mut me = Process::from_self();
    me.set_scheduler(Scheduler::Fifo)
        .map_err(|e| format!("{e:?}"))?;
    // iceoryx2 spreads 0-255 over the policy's range (1-99 for SCHED_FIFO on Linux).
    let uniform = (u32::from(priority.saturating_sub(1)) * 255)
        .div_ceil(98)
        .min(255) as u8;
    me.set_priority(uniform).map_err(|e| format!("{e:?}"))?;
    match me.get_scheduler() {
        Ok(Scheduler::Fifo) => Ok(()),
        other => Err(format!("the scheduler reads back as {other:?}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_are_checked_with_the_key() {
        let ok = RealtimeConfig {
            priority: 50,
            cpus: vec![0],
            lock_memory: true,
            busy_poll: true,
        };
        assert!(ok.validate().is_ok());
        assert!(ok.is_set());
        assert!(!RealtimeConfig::default().is_set());
        let e = RealtimeConfig {
            priority: 100,
            ..RealtimeConfig::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("realtime.priority") && e.contains("100"), "{e}");
        let e = RealtimeConfig {
            cpus: vec![4096],
            ..RealtimeConfig::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("realtime.cpus") && e.contains("4096"), "{e}");
    }

    #[test]
    fn nothing_set_does_nothing() {
        assert!(RealtimeConfig::default().apply().is_empty());
    }

    #[test]
    fn pinning_says_what_it_did() {
        // Core 0 exists everywhere; whether pinning is permitted here or not, there is one line
        // saying which, and the test thread is left on core 0 only when it was done.
        let lines = RealtimeConfig {
            cpus: vec![0],
            ..RealtimeConfig::default()
        }
        .apply();
        assert_eq!(lines.len(), 1);
        assert!(lines[0].starts_with("real time: "), "{lines:?}");
    }
}
