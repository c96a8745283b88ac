//! ISO 8608 road classes and their displacement-PSD limits.
//!
//! Gd(n) = Gd(n0) · (n/n0)^-w with n0 = 0.1 cycles/m and w = 2. Class k (A = 0) has its
//! geometric mean at 16·4^k × 10⁻⁶ m³ and spans a factor 4 (limits at the geometric means ×/÷ 2).

use serde::{Deserialize, Serialize};

/// Reference spatial frequency n0 of ISO 8608, cycles/m.
pub const N0_CYCLES_PER_M: f64 = 0.1;
/// Waviness exponent w of ISO 8608's simplified spectrum.
pub const WAVINESS: f64 = 2.0;
/// Default analysis band of the spatial road, cycles/m (wavelengths ≈ 0.35–100 m).
pub const DEFAULT_BAND_CYCLES_PER_M: (f64, f64) = (0.01, 2.83);

/// One of ISO 8608's eight road classes, A (smoothest) to H (roughest).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum IsoClass {
    /// Gd(n0) < 32e-6 m³.
    A,
    /// 32e-6 … 128e-6 m³.
    B,
    /// 128e-6 … 512e-6 m³.
    C,
    /// 512e-6 … 2048e-6 m³.
    D,
    /// 2048e-6 … 8192e-6 m³.
    E,
    /// 8192e-6 … 32768e-6 m³.
    F,
    /// 32768e-6 … 131072e-6 m³.
    G,
    /// ≥ 131072e-6 m³.
    H,
}

impl IsoClass {
    /// All classes in order A..H.
    pub const ALL: [IsoClass; 8] = [
        IsoClass::A,
        IsoClass::B,
        IsoClass::C,
        IsoClass::D,
        IsoClass::E,
        IsoClass::F,
        IsoClass::G,
        IsoClass::H,
    ];

    /// 0 for A … 7 for H.
    pub fn index(self) -> usize {
        self as usize
    }

    /// The class with index `i` (0 = A), if any.
    pub fn from_index(i: usize) -> Option<IsoClass> {
        Self::ALL.get(i).copied()
    }

    /// The class's letter.
    pub fn letter(self) -> char {
        (b'A' + self as u8) as char
    }

    /// Parses `A`–`H` (case-insensitive).
    pub fn from_letter(s: &str) -> Option<IsoClass> {
        let mut chars = s.trim().chars();
        let c = chars.next()?.to_ascii_uppercase();
        if chars.next().is_some() || !('A'..='H').contains(&c) {
            return None;
        }
        Self::from_index((c as u8 - b'A') as usize)
    }

    /// Geometric mean of the class's Gd(n0), m³ (16e-6 · 4^k).
    pub fn gd_geometric_mean_m3(self) -> f64 {
        16e-6 * 4f64.powi(self as i32)
    }

    /// Lower limit of the class's Gd(n0), m³ (0 for A).
    pub fn gd_lower_m3(self) -> f64 {
        if self == IsoClass::A {
            0.0
        } else {
            self.gd_geometric_mean_m3() / 2.0
        }
    }

    /// Upper limit of the class's Gd(n0), m³ (infinite for H).
    pub fn gd_upper_m3(self) -> f64 {
        if self == IsoClass::H {
            f64::INFINITY
        } else {
            self.gd_geometric_mean_m3() * 2.0
        }
    }

    /// How far `gd_n0_m3` lies inside this class's band, in classes (log4 of Gd(n0)): (above
    /// its lower limit, below its upper limit); infinite on the side A and H have no limit,
    /// negative on the side where the value lies outside the band. `None` for a non-finite or
    /// non-positive value.
    pub fn band_distances(self, gd_n0_m3: f64) -> Option<(f64, f64)> {
        if !(gd_n0_m3.is_finite() && gd_n0_m3 > 0.0) {
            return None;
        }
        // Class limits lie at half-integer class coordinates.
        let u = class_coordinate(gd_n0_m3) - (self.index() as f64 - 0.5);
        let lower = if self == IsoClass::A {
            f64::INFINITY
        } else {
            u
        };
        let upper = if self == IsoClass::H {
            f64::INFINITY
        } else {
            1.0 - u
        };
        Some((lower, upper))
    }

    /// How far `gd_n0_m3` lies inside this class's band: the distance to its nearer limit
    /// ([`IsoClass::band_distances`]), negative outside the band.
    pub fn margin(self, gd_n0_m3: f64) -> Option<f64> {
        self.band_distances(gd_n0_m3).map(|(lo, hi)| lo.min(hi))
    }

    /// The class whose band holds `gd_n0_m3`; `None` for a non-finite or non-positive value.
    pub fn classify_gd(gd_n0_m3: f64) -> Option<IsoClass> {
        if !(gd_n0_m3.is_finite() && gd_n0_m3 > 0.0) {
            return None;
        }
        // Continuous class index: 0 at A's geometric mean, one per factor 4.
        let k = class_coordinate(gd_n0_m3).round();
        Some(Self::from_index(k.clamp(0.0, 7.0) as usize).unwrap_or(IsoClass::H))
    }
}

/// Continuous class coordinate log4(Gd / 16e-6): 0 = A's geometric mean, 3 = D's, boundaries at
/// half-integers. Used for plots and for ±1-class scoring.
pub fn class_coordinate(gd_n0_m3: f64) -> f64 {
    (gd_n0_m3 / 16e-6).ln() / 4f64.ln()
}

/// The Gd(n0) at class coordinate `k`, m³: the inverse of [`class_coordinate`].
pub fn gd_at_class_coordinate(k: f64) -> f64 {
    16e-6 * 4f64.powf(k)
}

impl std::fmt::Display for IsoClass {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.letter())
    }
}

/// Letter of an optional class: `-` for none (the estimate-CSV convention).
pub fn class_letter(class: Option<IsoClass>) -> char {
    class.map_or('-', IsoClass::letter)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn band_distances_run_from_each_limit_and_are_open_at_a_and_h() {
        let at = |k: f64| gd_at_class_coordinate(k);
        let (lo, hi) = IsoClass::C.band_distances(at(2.3)).unwrap();
        assert!(
            (lo - 0.8).abs() < 1e-9 && (hi - 0.2).abs() < 1e-9,
            "{lo} {hi}"
        );
        assert!((IsoClass::C.margin(at(2.3)).unwrap() - 0.2).abs() < 1e-9);
        // Outside the band: negative on that side.
        assert!((IsoClass::C.margin(at(2.6)).unwrap() + 0.1).abs() < 1e-9);
        assert_eq!(
            IsoClass::A.band_distances(at(-4.0)).unwrap().0,
            f64::INFINITY
        );
        assert_eq!(
            IsoClass::H.band_distances(at(12.0)).unwrap().1,
            f64::INFINITY
        );
        assert_eq!(IsoClass::C.band_distances(f64::NAN), None);
        assert_eq!(IsoClass::C.margin(0.0), None);
    }

    #[test]
    fn limits_match_iso_table() {
        assert!((IsoClass::D.gd_lower_m3() - 512e-6).abs() < 1e-12);
        assert!((IsoClass::D.gd_upper_m3() - 2048e-6).abs() < 1e-12);
        assert!((IsoClass::H.gd_lower_m3() - 131072e-6).abs() < 1e-9);
        for c in IsoClass::ALL {
            assert_eq!(IsoClass::classify_gd(c.gd_geometric_mean_m3()), Some(c));
            assert_eq!(IsoClass::from_letter(&c.to_string()), Some(c));
            if c != IsoClass::A {
                assert_eq!(IsoClass::classify_gd(c.gd_lower_m3() * 1.01), Some(c));
            }
            if c != IsoClass::H {
                assert_eq!(IsoClass::classify_gd(c.gd_upper_m3() * 0.99), Some(c));
            }
        }
        assert_eq!(IsoClass::classify_gd(1e-12), Some(IsoClass::A));
        assert_eq!(IsoClass::classify_gd(f64::NAN), None);
        assert_eq!(IsoClass::from_letter("I"), None);
        assert_eq!(IsoClass::from_letter("-"), None);
    }
}
