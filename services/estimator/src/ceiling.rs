//! How well any estimator can classify a road from what it has seen of it: an information
//! ceiling for the class decision, to set the accuracy figures of a drive beside.
//!
//! # The bound
//! A stationary Gaussian road of displacement PSD Gd(n) = Gd(n0)·(n/n0)^-w, seen over `ℓ` m in
//! a band [lo, hi] cycles/m, gives about ℓ·(hi − lo) independent periodogram ordinates, each
//! exponential about Gd(n_k). Each carries a Fisher information of exactly 1 about ln Gd(n_k)
//! whatever its level, so for θ = (ln Gd(n0), w), with x = ln(n/n0) (integrals for the sums):
//!
//! - I₁₁ = ℓ·∫ dn, I₁₂ = −ℓ·∫ x dn, I₂₂ = ℓ·∫ x² dn + 1/σ_w²,
//!
//! where σ_w is the spread of the stretch's waviness about a mean known beforehand (the prior's
//! term, a van Trees bound for w; σ_w = 0: w known). No unbiased estimator of ln Gd(n0) has a
//! smaller variance than (I⁻¹)₁₁. Fitting octave energies instead of the ordinates loses almost
//! nothing of it: the ordinates' slope inside an octave holds a few per cent of the
//! information on w.
//!
//! # The ceiling
//! An estimate with a Gaussian error of that standard deviation σ (in classes, log4) falls in
//! the true class with probability 1 − Q(u/σ) − Q((1 − u)/σ), u the true level's place inside
//! its class (0 at the lower limit, 1 at the upper; class A has no lower neighbour, H no upper).
//! Averaged over the samples of a drive this is the exact accuracy no estimator reaches with the
//! same road seen, even one fed the true road and told where each stretch starts and ends.

use crate::iso8608::{IsoClass, N0_CYCLES_PER_M};

/// What an estimator has seen of one stretch of road, and what it knows beforehand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StretchView {
    /// Length of the stretch's road seen, m (full-size, like the band).
    pub seen_m: f64,
    /// Band of spatial frequencies seen (lo, hi), cycles/m; empty (hi ≤ lo) when none.
    pub band_cycles_per_m: (f64, f64),
    /// Standard deviation of the stretch's waviness about its known mean (0: w known).
    pub waviness_sd: f64,
}

/// The smallest standard deviation of ln Gd(n0) an unbiased estimator can have from `view`
/// (Cramér–Rao, with the waviness's prior); infinite when nothing was seen.
pub fn ln_gd_n0_sd(view: &StretchView) -> f64 {
    let (lo, hi) = view.band_cycles_per_m;
    let seen = view.seen_m;
    if !(seen > 0.0 && lo > 0.0 && hi > lo && hi.is_finite()) {
        return f64::INFINITY;
    }
    // Antiderivatives of 1, x and x² in n, x = ln(n/n0).
    let moments = |n: f64| {
        let x = (n / N0_CYCLES_PER_M).ln();
        (n, n * (x - 1.0), n * (x * x - 2.0 * x + 2.0))
    };
    let ((a0, a1, a2), (b0, b1, b2)) = (moments(lo), moments(hi));
    let i11 = seen * (b0 - a0);
    if view.waviness_sd <= 0.0 {
        return (1.0 / i11).sqrt();
    }
    let i12 = -seen * (b1 - a1);
    let i22 = seen * (b2 - a2) + 1.0 / (view.waviness_sd * view.waviness_sd);
    let det = i11 * i22 - i12 * i12;
    if det > 0.0 {
        (i22 / det).sqrt()
    } else {
        f64::INFINITY
    }
}

/// The probability that a reading of Gd(n0) with a Gaussian error of `sd_classes` (log4)
/// about the true `gd_n0_m3` names the true class; 0 for a non-positive or non-finite level.
pub fn right_class_probability(gd_n0_m3: f64, sd_classes: f64) -> f64 {
    let Some(class) = IsoClass::classify_gd(gd_n0_m3) else {
        return 0.0;
    };
    if sd_classes.is_nan() {
        return 0.0;
    }
    let Some((lower, upper)) = class.band_distances(gd_n0_m3) else {
        return 0.0;
    };
    // A side without a limit holds no error (checked by class: an infinite `sd_classes` would
    // make ∞/∞).
    let k = class.index();
    let below = if k > 0 {
        normal_tail(lower / sd_classes)
    } else {
        0.0
    };
    let above = if k + 1 < IsoClass::ALL.len() {
        normal_tail(upper / sd_classes)
    } else {
        0.0
    };
    (1.0 - below - above).max(0.0)
}

/// The ceiling for one sample: [`right_class_probability`] of the bound [`ln_gd_n0_sd`].
pub fn right_class_ceiling(gd_n0_m3: f64, view: &StretchView) -> f64 {
    right_class_probability(gd_n0_m3, ln_gd_n0_sd(view) / 4f64.ln())
}

/// Q(z) = P(Z > z) of a standard normal Z (Q(±∞) = 0 / 1).
fn normal_tail(z: f64) -> f64 {
    0.5 * erfc(z / std::f64::consts::SQRT_2)
}

/// The complementary error function, relative error below 1.2e-7 (a Chebyshev fit of
/// t·exp(−x² + P(t)), t = 1/(1 + |x|/2)).
fn erfc(x: f64) -> f64 {
    if x.is_nan() {
        return f64::NAN;
    }
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let coeffs = [
        -1.265_512_23,
        1.000_023_68,
        0.374_091_96,
        0.096_784_18,
        -0.186_288_06,
        0.278_868_07,
        -1.135_203_98,
        1.488_515_87,
        -0.822_152_23,
        0.170_872_77,
    ];
    let poly = coeffs.iter().rev().fold(0.0, |acc, c| c + t * acc);
    let r = t * (-z * z + poly).exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(seen_m: f64, waviness_sd: f64) -> StretchView {
        StretchView {
            seen_m,
            band_cycles_per_m: (1.0 / 16.0, 2.5),
            waviness_sd,
        }
    }

    /// The same bound summed over the periodogram's ordinates k/ℓ, one by one.
    fn ordinate_sum_sd(v: &StretchView) -> f64 {
        let (lo, hi) = v.band_cycles_per_m;
        let (mut i11, mut i12, mut i22) = (0.0, 0.0, 1.0 / (v.waviness_sd * v.waviness_sd));
        let first = (lo * v.seen_m).ceil() as u64;
        let last = (hi * v.seen_m).floor() as u64;
        for k in first..=last {
            let x = (k as f64 / v.seen_m / N0_CYCLES_PER_M).ln();
            i11 += 1.0;
            i12 -= x;
            i22 += x * x;
        }
        (i22 / (i11 * i22 - i12 * i12)).sqrt()
    }

    #[test]
    fn the_integral_form_matches_the_sum_over_the_ordinates() {
        for (seen, sd) in [(50.0, 0.15), (150.0, 0.15), (600.0, 0.05), (150.0, 10.0)] {
            let v = view(seen, sd);
            let (a, b) = (ln_gd_n0_sd(&v), ordinate_sum_sd(&v));
            assert!((a / b - 1.0).abs() < 0.03, "{seen} m, sd {sd}: {a} vs {b}");
        }
    }

    #[test]
    fn with_the_waviness_known_the_bound_is_one_over_the_root_of_the_ordinates() {
        let v = view(150.0, 0.0);
        let n = 150.0 * (2.5 - 1.0 / 16.0);
        assert!((ln_gd_n0_sd(&v) - 1.0 / f64::sqrt(n)).abs() < 1e-12);
    }

    #[test]
    fn more_road_or_a_known_waviness_tightens_the_bound() {
        let mut last = f64::INFINITY;
        for seen in [5.0, 25.0, 75.0, 150.0, 600.0] {
            let sd = ln_gd_n0_sd(&view(seen, 0.15));
            assert!(sd < last, "{seen} m: {sd}");
            last = sd;
        }
        assert!(ln_gd_n0_sd(&view(150.0, 0.0)) < ln_gd_n0_sd(&view(150.0, 0.05)));
        assert!(ln_gd_n0_sd(&view(150.0, 0.05)) < ln_gd_n0_sd(&view(150.0, 0.5)));
        // The level is read far above n0, so a free w costs most of it.
        assert!(ln_gd_n0_sd(&view(150.0, 10.0)) > 2.0 * ln_gd_n0_sd(&view(150.0, 0.0)));
    }

    #[test]
    fn nothing_seen_gives_no_information() {
        assert_eq!(ln_gd_n0_sd(&view(0.0, 0.15)), f64::INFINITY);
        let empty = StretchView {
            band_cycles_per_m: (1.0, 0.5),
            ..view(100.0, 0.15)
        };
        assert_eq!(ln_gd_n0_sd(&empty), f64::INFINITY);
        let c = IsoClass::C.gd_geometric_mean_m3();
        assert_eq!(right_class_ceiling(c, &empty), 0.0);
        // Class A has no class below it: a reading of no information is right half the time.
        let a = IsoClass::A.gd_geometric_mean_m3();
        assert!((right_class_ceiling(a, &empty) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn the_probability_follows_the_place_inside_the_class() {
        let centre = IsoClass::C.gd_geometric_mean_m3();
        let near_limit = centre * 4f64.powf(0.45);
        // At the centre, 0.5 class from either limit: 1 − 2·Q(0.5/0.1).
        let p = right_class_probability(centre, 0.1);
        assert!((p - (1.0 - 2.0 * 2.866_515_7e-7)).abs() < 1e-9, "{p}");
        // 0.05 class from the upper limit: about Q(−0.5) = 0.69.
        let p = right_class_probability(near_limit, 0.1);
        assert!((p - 0.691_462).abs() < 1e-5, "{p}");
        assert_eq!(right_class_probability(-1.0, 0.1), 0.0);
        assert_eq!(right_class_probability(f64::NAN, 0.1), 0.0);
    }

    #[test]
    fn the_normal_tail_is_right_to_seven_digits() {
        for (z, q) in [
            (0.0, 0.5),
            (1.0, 0.158_655_25),
            (2.0, 0.022_750_132),
            (-1.5, 0.933_192_8),
            (5.0, 2.866_515_7e-7),
        ] {
            let got = normal_tail(z);
            assert!((got / q - 1.0).abs() < 2e-7, "Q({z}) = {got}, want {q}");
        }
        assert_eq!(normal_tail(f64::INFINITY), 0.0);
        assert_eq!(normal_tail(f64::NEG_INFINITY), 1.0);
    }
}
