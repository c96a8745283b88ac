//! The observer's design cache: the Kalman observer's Riccati solutions kept in files between
//! starts ([`SolutionStore`]), read instead of solved whenever the vehicle, rate and settings
//! are ones it has designed for before. Since the estimator solves them in deflection
//! coordinates (about 1 ms at 1 kHz, half a second before) this saves little; it stays for
//! designs whose solve is slow.
//!
//! One file per design, `kalman-<key>.riccati` (the key is the estimator's hash of every input
//! the solutions depend on): a magic line, the count, the values as little-endian `f64`, and an
//! FNV-1a checksum of all that. A file that is short, damaged or of another count is not used
//! (a warning names it and why) and the design is solved again and rewritten. Files are written
//! to a temporary name and renamed, so a crash never leaves half a file under the real name.

use std::path::{Path, PathBuf};

use roadprof_estimator::fnv::Fnv1a;
use roadprof_estimator::observe::SolutionStore;

use crate::log;

const MAGIC: &[u8; 8] = b"RPRICC01";

/// Riccati solutions in files of one folder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileSolutionStore {
    dir: PathBuf,
}

impl FileSolutionStore {
    /// A store in `dir` (created on the first save).
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        FileSolutionStore { dir: dir.into() }
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The file of `key`.
    pub fn file(&self, key: u64) -> PathBuf {
        self.dir.join(format!("kalman-{key:016x}.riccati"))
    }
}

/// The values of a cache file's bytes, or why they cannot be used.
fn decode(bytes: &[u8], len: usize) -> Result<Vec<f64>, String> {
    let body_len = MAGIC.len() + 8 + 8 * len;
    if bytes.len() != body_len + 8 {
        return Err(format!(
            "{} bytes, a design of {len} values has {}",
            bytes.len(),
            body_len + 8
        ));
    }
    let (body, sum) = bytes.split_at(body_len);
    if &body[..MAGIC.len()] != MAGIC {
        return Err("not a roadprof Riccati file".into());
    }
    let word = |b: &[u8]| u64::from_le_bytes(b.try_into().unwrap_or([0; 8]));
    if word(sum) != Fnv1a::of(body) {
        return Err("checksum mismatch (damaged)".into());
    }
    let count = word(&body[MAGIC.len()..MAGIC.len() + 8]);
    if count != len as u64 {
        return Err(format!("{count} values, expected {len}"));
    }
    Ok(body[MAGIC.len() + 8..]
        .chunks_exact(8)
        .map(|c| f64::from_bits(word(c)))
        .collect())
}

fn encode(values: &[f64]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(MAGIC.len() + 16 + 8 * values.len());
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&(values.len() as u64).to_le_bytes());
    for v in values {
        bytes.extend_from_slice(&v.to_bits().to_le_bytes());
    }
    let sum = Fnv1a::of(&bytes);
    bytes.extend_from_slice(&sum.to_le_bytes());
    bytes
}

impl SolutionStore for FileSolutionStore {
    fn load(&self, key: u64, len: usize) -> Option<Vec<f64>> {
        let path = self.file(key);
        let bytes = match std::fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return None,
            Err(e) => {
                log::warn(&format!(
                    "design cache {}: {e}; solving again",
                    path.display()
                ));
                return None;
            }
        };
        match decode(&bytes, len) {
            Ok(values) => {
                log::info(&format!("design read from the cache {}", path.display()));
                Some(values)
            }
            Err(why) => {
                log::warn(&format!(
                    "design cache {}: {why}; solving again",
                    path.display()
                ));
                None
            }
        }
    }

    fn save(&self, key: u64, values: &[f64]) {
        let path = self.file(key);
        let tmp = self
            .dir
            .join(format!(".kalman-{key:016x}.{}.tmp", std::process::id()));
        let written = std::fs::create_dir_all(&self.dir)
            .and_then(|()| std::fs::write(&tmp, encode(values)))
            .and_then(|()| std::fs::rename(&tmp, &path));
        match written {
            Ok(()) => log::info(&format!("design kept in the cache {}", path.display())),
            Err(e) => {
                let _ = std::fs::remove_file(&tmp);
                log::warn(&format!(
                    "design cache {}: {e}; the next start solves again",
                    path.display()
                ));
            }
        }
    }
}

/// The default folder: `$XDG_CACHE_HOME/roadprof/designs`, else `$HOME/.cache/roadprof/designs`
/// (None when neither is set).
pub fn default_dir() -> Option<PathBuf> {
    let nonempty = |k: &str| {
        std::env::var_os(k)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    nonempty("XDG_CACHE_HOME")
        .or_else(|| nonempty("HOME").map(|h| h.join(".cache")))
        .map(|c| c.join("roadprof").join("designs"))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("roadprof-cache-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn values_round_trip_and_damage_is_refused() {
        let dir = scratch("roundtrip");
        let store = FileSolutionStore::new(&dir);
        let values = [1.5, -0.0, f64::MIN_POSITIVE, 1e300, 3.0];
        assert_eq!(store.load(7, 5), None, "nothing kept yet");
        store.save(7, &values);
        let back = store.load(7, 5).unwrap();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back), bits(&values));
        assert_eq!(store.load(7, 6), None, "another count");
        assert_eq!(store.load(8, 5), None, "another key");
        // One bit flipped in a value: the checksum refuses the file.
        let path = store.file(7);
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[20] ^= 1;
        assert!(decode(&bytes, 5).unwrap_err().contains("checksum"));
        std::fs::write(&path, &bytes).unwrap();
        assert_eq!(store.load(7, 5), None);
        // Cut short, or not ours.
        assert!(decode(&bytes[..30], 5).is_err());
        assert!(decode(&encode(&values)[..], 5).is_ok());
        let mut foreign = encode(&values);
        foreign[0] = b'X';
        assert!(decode(&foreign, 5).unwrap_err().contains("not a roadprof"));
        // A folder that cannot be made: nothing kept, no panic, no stray file.
        let blocked = FileSolutionStore::new(path.join("inside-a-file"));
        blocked.save(9, &values);
        assert_eq!(blocked.load(9, 5), None);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
