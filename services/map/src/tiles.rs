//! Road tiles: H3 cells at resolution 11 (hexagons about 25 m a side, 50 m across), grouped in
//! regions (their resolution-5 parents, about 250 km²) so map instances can split the tile
//! space by region.

use h3o::{CellIndex, LatLng, Resolution};
use roadprof_estimator::sim::great_circle_m;

/// Resolution of the map's tiles: mean hexagon edge ≈ 25 m, so a tile is ≈ 50 m across.
pub const TILE_RESOLUTION: Resolution = Resolution::Eleven;

/// Resolution of the regions tiles are grouped in (mean edge ≈ 8.5 km).
pub const REGION_RESOLUTION: Resolution = Resolution::Five;

/// Spacing of the points a segment is sampled at to find the tiles it crosses, m (well under a
/// tile's edge, so no crossed tile is skipped by more than a corner).
pub const COVER_STEP_M: f64 = 2.0;

/// Why a position has no tile.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TileError {
    /// Latitude or longitude not finite or outside its range.
    #[error(
        "position ({lat_deg}, {lon_deg}) is not a latitude in -90..=90 and a longitude in -180..=180"
    )]
    Position {
        /// Latitude given, degrees.
        lat_deg: f64,
        /// Longitude given, degrees.
        lon_deg: f64,
    },
    /// Not the hexadecimal of an H3 cell at the tile resolution.
    #[error("'{0}' is not a tile id (an H3 cell at resolution 11, hexadecimal)")]
    Id(String),
}

/// One tile of road.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Tile(CellIndex);

impl Tile {
    /// The tile holding a position (degrees).
    pub fn at(lat_deg: f64, lon_deg: f64) -> Result<Tile, TileError> {
        let bad = || TileError::Position { lat_deg, lon_deg };
        if !((-90.0..=90.0).contains(&lat_deg) && (-180.0..=180.0).contains(&lon_deg)) {
            return Err(bad());
        }
        let ll = LatLng::new(lat_deg, lon_deg).map_err(|_| bad())?;
        Ok(Tile(ll.to_cell(TILE_RESOLUTION)))
    }

    /// The tile of a stored 64-bit index.
    pub fn from_u64(raw: u64) -> Result<Tile, TileError> {
        let cell = CellIndex::try_from(raw).map_err(|_| TileError::Id(format!("{raw:x}")))?;
        if cell.resolution() != TILE_RESOLUTION {
            return Err(TileError::Id(cell.to_string()));
        }
        Ok(Tile(cell))
    }

    /// The tile of its hexadecimal id.
    pub fn parse(id: &str) -> Result<Tile, TileError> {
        let raw = u64::from_str_radix(id, 16).map_err(|_| TileError::Id(id.to_string()))?;
        Tile::from_u64(raw).map_err(|_| TileError::Id(id.to_string()))
    }

    /// The 64-bit index (what the store keys on).
    pub fn as_u64(self) -> u64 {
        u64::from(self.0)
    }

    /// Hexadecimal id, as in keys and GeoJSON.
    pub fn id(self) -> String {
        self.0.to_string()
    }

    /// Hexadecimal id of the tile's region.
    pub fn region(self) -> String {
        self.0
            .parent(REGION_RESOLUTION)
            .map_or_else(|| self.id(), |p| p.to_string())
    }

    /// Zenoh key of the tile (`roadprof/map/<region>/<tile>`).
    pub fn key(self) -> String {
        roadprof_proto::zenoh::tile_key(&self.region(), &self.id())
    }

    /// Centre (lat, lon), degrees.
    pub fn centre(self) -> (f64, f64) {
        let ll = LatLng::from(self.0);
        (ll.lat(), ll.lng())
    }

    /// Boundary vertices (lat, lon), degrees, in order, not closed.
    pub fn boundary(self) -> Vec<(f64, f64)> {
        self.0
            .boundary()
            .iter()
            .map(|ll| (ll.lat(), ll.lng()))
            .collect()
    }
}

/// The tiles a straight stretch from `start` to `end` (lat, lon in degrees) crosses, each with
/// the length of the stretch inside it, m, in the order first reached. A stretch with a bad
/// end is an error; one of zero length covers the tile of its start with length 0.
pub fn cover(start: (f64, f64), end: (f64, f64)) -> Result<Vec<(Tile, f64)>, TileError> {
    let first = Tile::at(start.0, start.1)?;
    Tile::at(end.0, end.1)?;
    let length = great_circle_m(start, end);
    // Linear interpolation in degrees is exact enough over a road segment (≈ 100 m).
    let steps = (length / COVER_STEP_M).ceil().max(1.0) as usize;
    let piece = length / steps as f64;
    let mut out: Vec<(Tile, f64)> = Vec::new();
    for k in 0..steps {
        let f = (k as f64 + 0.5) / steps as f64;
        let p = (
            start.0 + f * (end.0 - start.0),
            start.1 + f * (end.1 - start.1),
        );
        let tile = Tile::at(p.0, p.1)?;
        match out.iter_mut().find(|(t, _)| *t == tile) {
            Some((_, len)) => *len += piece,
            None => out.push((tile, piece)),
        }
    }
    if out.is_empty() {
        out.push((first, 0.0));
    }
    Ok(out)
}

/// The tiles a path of straight legs through `points` crosses, each with the path's length
/// inside it, m, in the order first reached (a tile met by two legs sums both).
pub fn cover_path(points: &[(f64, f64)]) -> Result<Vec<(Tile, f64)>, TileError> {
    let mut out: Vec<(Tile, f64)> = Vec::new();
    for leg in points.windows(2) {
        for (tile, len) in cover(leg[0], leg[1])? {
            match out.iter_mut().find(|(t, _)| *t == tile) {
                Some((_, total)) => *total += len,
                None => out.push((tile, len)),
            }
        }
    }
    if out.is_empty()
        && let Some(&(lat, lon)) = points.first()
    {
        out.push((Tile::at(lat, lon)?, 0.0));
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn tiles_are_about_fifty_metres() {
        let t = Tile::at(45.1885, 5.7245).unwrap();
        let b = t.boundary();
        assert_eq!(b.len(), 6);
        let c = t.centre();
        for v in &b {
            let r = great_circle_m(c, *v);
            assert!((15.0..40.0).contains(&r), "centre to vertex {r} m");
        }
        assert_eq!(Tile::at(c.0, c.1).unwrap(), t);
        assert_eq!(Tile::parse(&t.id()).unwrap(), t);
        assert_eq!(Tile::from_u64(t.as_u64()).unwrap(), t);
        assert!(t.key().starts_with("roadprof/map/85"));
        assert!(t.key().ends_with(&t.id()));
    }

    #[test]
    fn bad_positions_and_ids_are_refused() {
        assert!(Tile::at(f64::NAN, 5.0).is_err());
        assert!(Tile::at(91.0, 5.0).is_err());
        assert!(Tile::at(45.0, 181.0).is_err());
        assert!(Tile::parse("zz").is_err());
        assert!(Tile::parse("").is_err());
        // A valid cell at another resolution is not a tile.
        let region = Tile::at(45.0, 5.0).unwrap().region();
        assert!(Tile::parse(&region).is_err());
    }

    #[test]
    fn a_stretch_covers_its_tiles_with_its_length() {
        let a = (45.1885, 5.7245);
        let b = (45.1894, 5.7245); // ≈ 100 m north
        let tiles = cover(a, b).unwrap();
        let total: f64 = tiles.iter().map(|(_, l)| l).sum();
        assert!((total - great_circle_m(a, b)).abs() < 1e-6);
        assert!((2..=5).contains(&tiles.len()), "{} tiles", tiles.len());
        assert_eq!(tiles[0].0, Tile::at(a.0, a.1).unwrap());
        // Round a corner: two legs through the midpoint, length of both.
        let c = (45.1894, 5.7258); // ≈ 100 m east of b
        let path = cover_path(&[a, b, c]).unwrap();
        let total: f64 = path.iter().map(|(_, l)| l).sum();
        assert!((total - great_circle_m(a, b) - great_circle_m(b, c)).abs() < 1e-6);
        assert!(path.iter().any(|(t, _)| *t == Tile::at(b.0, b.1).unwrap()));
        let zero = cover(a, a).unwrap();
        assert_eq!(zero.len(), 1);
        assert!(cover(a, (f64::NAN, 0.0)).is_err());
    }
}
