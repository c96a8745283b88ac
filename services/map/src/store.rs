//! The map's embedded transactional store (redb, one file `map.redb` in the store directory).
//!
//! A batch of segments is applied in one write transaction, committed durably before anything
//! is counted: a report the map has counted survives SIGKILL or power loss. At start the whole
//! store is read back and every record checked; a damaged store is refused with what is
//! damaged, rather than served half-read.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use redb::{Database, DatabaseError, ReadableDatabase, ReadableTable, TableDefinition};

use crate::aggregate::{Report, TileState};
use crate::tiles::Tile;

/// Tile index → JSON of its [`TileState`].
const TILES: TableDefinition<u64, &[u8]> = TableDefinition::new("tiles");
/// (tile index, vehicle id) → last report's arrival, ms (the distinct vehicles per tile).
const SEEN: TableDefinition<(u64, &str), u64> = TableDefinition::new("tile_vehicles");
/// Named counters: `schema` and `segments`.
const META: TableDefinition<&str, u64> = TableDefinition::new("meta");

/// Layout version of the store's records.
pub const SCHEMA: u64 = 1;

/// File name of the store in its directory.
pub const FILE_NAME: &str = "map.redb";

/// Why the store failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The directory or file could not be made or opened.
    #[error("store {path}: {reason}")]
    Open {
        /// The store file.
        path: String,
        /// What went wrong.
        reason: String,
    },
    /// The file is not a readable store, or a record in it is damaged.
    #[error("store {path} is damaged: {what}: {reason} (move it away to start an empty map)")]
    Damaged {
        /// The store file.
        path: String,
        /// Which part.
        what: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A write transaction failed (nothing of its batch is counted).
    #[error("store {path}: writing a batch failed: {reason}")]
    Write {
        /// The store file.
        path: String,
        /// What went wrong.
        reason: String,
    },
}

/// One accepted segment waiting to be committed.
#[derive(Debug, Clone, PartialEq)]
pub struct Pending {
    /// The vehicle that sent it.
    pub vehicle: String,
    /// Arrival, ms since the Unix epoch.
    pub at_ms: u64,
    /// Its reports, per tile crossed.
    pub reports: Vec<(Tile, Report)>,
}

/// What the store held when opened.
#[derive(Debug, Default)]
pub struct Contents {
    /// Every tile.
    pub tiles: HashMap<Tile, TileState>,
    /// Segments counted, all time.
    pub segments: u64,
}

/// The open store.
pub struct Store {
    db: Database,
    path: PathBuf,
}

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Store").field("path", &self.path).finish()
    }
}

impl Store {
    /// Opens (or creates) the store in `dir` and reads it all back, checking every record.
    pub fn open(dir: &Path) -> Result<(Store, Contents), StoreError> {
        let path = dir.join(FILE_NAME);
        let shown = path.display().to_string();
        std::fs::create_dir_all(dir).map_err(|e| StoreError::Open {
            path: shown.clone(),
            reason: format!("cannot create the directory: {e}"),
        })?;
        let db = Database::create(&path).map_err(|e| match e {
            DatabaseError::DatabaseAlreadyOpen => StoreError::Open {
                path: shown.clone(),
                reason: "already open in another process (another map on the same --store?)".into(),
            },
            DatabaseError::Storage(redb::StorageError::Io(io)) => StoreError::Open {
                path: shown.clone(),
                reason: io.to_string(),
            },
            other => StoreError::Damaged {
                path: shown.clone(),
                what: "the file".into(),
                reason: other.to_string(),
            },
        })?;
        let store = Store { db, path };
        store.init()?;
        let contents = store.load()?;
        Ok((store, contents))
    }

    fn damaged(&self, what: impl Into<String>, reason: impl ToString) -> StoreError {
        StoreError::Damaged {
            path: self.path.display().to_string(),
            what: what.into(),
            reason: reason.to_string(),
        }
    }

    fn write_error(&self, reason: impl ToString) -> StoreError {
        StoreError::Write {
            path: self.path.display().to_string(),
            reason: reason.to_string(),
        }
    }

    /// Creates the tables of a new store and stamps its schema; checks an old one's.
    fn init(&self) -> Result<(), StoreError> {
        let txn = self
            .db
            .begin_write()
            .map_err(|e| self.damaged("the file", e))?;
        {
            txn.open_table(TILES)
                .map_err(|e| self.damaged("table tiles", e))?;
            txn.open_table(SEEN)
                .map_err(|e| self.damaged("table tile_vehicles", e))?;
            let mut meta = txn
                .open_table(META)
                .map_err(|e| self.damaged("table meta", e))?;
            let schema = meta
                .get("schema")
                .map_err(|e| self.damaged("meta schema", e))?
                .map(|g| g.value());
            match schema {
                None => {
                    meta.insert("schema", SCHEMA)
                        .map_err(|e| self.write_error(e))?;
                }
                Some(SCHEMA) => {}
                Some(other) => {
                    return Err(self.damaged(
                        "meta schema",
                        format!("schema {other}, this map reads {SCHEMA}"),
                    ));
                }
            }
        }
        txn.commit().map_err(|e| self.write_error(e))
    }

    fn load(&self) -> Result<Contents, StoreError> {
        let txn = self
            .db
            .begin_read()
            .map_err(|e| self.damaged("the file", e))?;
        let tiles = txn
            .open_table(TILES)
            .map_err(|e| self.damaged("table tiles", e))?;
        let mut out = Contents::default();
        for row in tiles.iter().map_err(|e| self.damaged("table tiles", e))? {
            let (k, v) = row.map_err(|e| self.damaged("table tiles", e))?;
            let raw = k.value();
            let tile =
                Tile::from_u64(raw).map_err(|e| self.damaged(format!("tile key {raw:x}"), e))?;
            let state: TileState = serde_json::from_slice(v.value())
                .map_err(|e| self.damaged(format!("tile {}", tile.id()), e))?;
            out.tiles.insert(tile, state);
        }
        let meta = txn
            .open_table(META)
            .map_err(|e| self.damaged("table meta", e))?;
        out.segments = meta
            .get("segments")
            .map_err(|e| self.damaged("meta segments", e))?
            .map_or(0, |g| g.value());
        Ok(out)
    }

    /// Applies a batch in one durable transaction, starting from `tiles` (the committed
    /// state); returns the tiles it changed, to be merged into `tiles` only once committed.
    pub fn apply(
        &self,
        batch: &[Pending],
        tiles: &HashMap<Tile, TileState>,
        window: usize,
    ) -> Result<HashMap<Tile, TileState>, StoreError> {
        let mut changed: HashMap<Tile, TileState> = HashMap::new();
        let txn = self.db.begin_write().map_err(|e| self.write_error(e))?;
        {
            let mut seen = txn.open_table(SEEN).map_err(|e| self.write_error(e))?;
            for p in batch {
                for (tile, report) in &p.reports {
                    let new_vehicle = seen
                        .insert((tile.as_u64(), p.vehicle.as_str()), p.at_ms)
                        .map_err(|e| self.write_error(e))?
                        .is_none();
                    let state = changed
                        .entry(*tile)
                        .or_insert_with(|| tiles.get(tile).cloned().unwrap_or_default());
                    state.add(*report, p.at_ms, new_vehicle, window);
                }
            }
            let mut table = txn.open_table(TILES).map_err(|e| self.write_error(e))?;
            for (tile, state) in &changed {
                let bytes = serde_json::to_vec(state).map_err(|e| self.write_error(e))?;
                table
                    .insert(tile.as_u64(), bytes.as_slice())
                    .map_err(|e| self.write_error(e))?;
            }
            let mut meta = txn.open_table(META).map_err(|e| self.write_error(e))?;
            let before = meta
                .get("segments")
                .map_err(|e| self.write_error(e))?
                .map_or(0, |g| g.value());
            meta.insert("segments", before + batch.len() as u64)
                .map_err(|e| self.write_error(e))?;
        }
        txn.commit().map_err(|e| self.write_error(e))?;
        Ok(changed)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("roadprof-map-store-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    fn pending(vehicle: &str, tile: Tile, class: u8) -> Pending {
        Pending {
            vehicle: vehicle.into(),
            at_ms: 1000,
            reports: vec![(
                tile,
                Report {
                    weight_m: 30.0,
                    class: Some(class),
                    gd_n0_m3: Some(1e-5),
                    iri_m_per_km: Some(2.5),
                },
            )],
        }
    }

    #[test]
    fn committed_batches_survive_reopening() {
        let dir = scratch("reopen");
        let t = Tile::at(45.19, 5.72).unwrap();
        {
            let (store, mut c) = Store::open(&dir).unwrap();
            assert!(c.tiles.is_empty());
            let batch = [pending("a", t, 2), pending("b", t, 2), pending("a", t, 3)];
            let changed = store.apply(&batch, &c.tiles, 64).unwrap();
            c.tiles.extend(changed);
            let changed = store.apply(&[pending("c", t, 2)], &c.tiles, 64).unwrap();
            assert_eq!(changed[&t].reports, 4);
        }
        let (_, c) = Store::open(&dir).unwrap();
        assert_eq!(c.segments, 4);
        let s = &c.tiles[&t];
        assert_eq!((s.reports, s.vehicles), (4, 3));
        assert_eq!(s.summary().class, Some(2));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_damaged_store_is_refused_with_what_is_damaged() {
        let dir = scratch("damaged");
        let t = Tile::at(45.19, 5.72).unwrap();
        {
            let (store, c) = Store::open(&dir).unwrap();
            store.apply(&[pending("a", t, 1)], &c.tiles, 64).unwrap();
            // A record that is not a tile state (as a bad disk or another writer would leave).
            let txn = store.db.begin_write().unwrap();
            txn.open_table(TILES)
                .unwrap()
                .insert(t.as_u64(), b"{\"reports\":".as_slice())
                .unwrap();
            txn.commit().unwrap();
        }
        let e = Store::open(&dir).unwrap_err().to_string();
        assert!(e.contains("damaged") && e.contains(&t.id()), "{e}");
        // A file that is not a store at all.
        std::fs::write(dir.join(FILE_NAME), vec![0x5a; 8192]).unwrap();
        let e = Store::open(&dir).unwrap_err().to_string();
        assert!(e.contains("damaged") && e.contains(FILE_NAME), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_store_open_elsewhere_is_named() {
        let dir = scratch("twice");
        let (_store, _) = Store::open(&dir).unwrap();
        let e = Store::open(&dir).unwrap_err().to_string();
        assert!(e.contains("already open"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
