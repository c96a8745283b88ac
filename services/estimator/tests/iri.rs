//! The IRI against computations that share none of its code: a fine RK4 of the Golden Car in
//! elevation form, the analytic steady state on sinusoids, and the state-transition
//! coefficients published with the standard.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::f64::consts::PI;

use nalgebra::Complex;
use roadprof_estimator::iri::{Discretisation, IriMeter, base_samples, iri_profile};
use roadprof_estimator::iso8608::IsoClass;
use roadprof_estimator::sim::road_ifft::{EventKind, RoadEvent, RoughRoad, RoughRoadSpec, Stretch};

/// Golden Car constants and speed, written out again here on purpose (TP 46).
const K1: f64 = 653.0;
const K2: f64 = 63.3;
const C: f64 = 6.0;
const MU: f64 = 0.15;
const V: f64 = 80.0 / 3.6;

/// A measured-like test road: class C then D (waviness 2), a pothole and a speed bump.
fn test_road(length_m: f64, dx: f64) -> Vec<f64> {
    let stretch = |class: IsoClass, length_m: f64| Stretch {
        class,
        length_m,
        gd_n0_m3: class.gd_geometric_mean_m3(),
        waviness: 2.0,
    };
    let mut spec = RoughRoadSpec::new(
        3,
        vec![
            stretch(IsoClass::C, 0.5 * length_m + 10.0),
            stretch(IsoClass::D, 0.5 * length_m + 10.0),
        ],
    );
    spec.events = vec![
        RoadEvent {
            kind: EventKind::Pothole,
            start_m: 0.3 * length_m,
            length_m: 0.6,
            height_m: -0.03,
        },
        RoadEvent {
            kind: EventKind::SpeedBump,
            start_m: 0.7 * length_m,
            length_m: 3.0,
            height_m: 0.07,
        },
    ];
    let road = RoughRoad::build(&spec).unwrap();
    let n = (length_m / dx).round() as usize;
    (0..=n).map(|i| road.height_at(i as f64 * dx)).collect()
}

/// Golden Car in elevation form: state (z_s, ż_s, z_u, ż_u), road height `y`.
fn derivative(s: [f64; 4], y: f64) -> [f64; 4] {
    let stroke = K2 * (s[0] - s[2]) + C * (s[1] - s[3]);
    [s[1], -stroke, s[3], (stroke - K1 * (s[2] - y)) / MU]
}

/// IRI per segment by RK4 in time, `substeps` per sample, on the profile smoothed by the
/// b-sample moving average and interpolated linearly between smoothed points; the output is
/// |ż_s − ż_u| / V at every smoothed point. Same conventions as the library (lead-in slope from
/// the raw profile's first 11 m; a step counts in the segment holding its base's centre).
fn rk4_iri(z: &[f64], dx: f64, segment_m: f64, substeps: usize) -> (Vec<f64>, f64) {
    let b = base_samples(dx);
    let smooth: Vec<f64> = z
        .windows(b)
        .map(|w| w.iter().sum::<f64>() / b as f64)
        .collect();
    let i11 = (11.0 / dx).round() as usize;
    let grade = (z[i11] - z[0]) / (i11 as f64 * dx);
    let mut s = [smooth[0], V * grade, smooth[0], V * grade];
    let h = dx / V / substeps as f64;
    let (mut sums, mut counts) = (Vec::<f64>::new(), Vec::<f64>::new());
    let (mut total, mut steps) = (0.0, 0.0);
    for j in 0..smooth.len() - 1 {
        let (y0, y1) = (smooth[j], smooth[j + 1]);
        for k in 0..substeps {
            let at = |f: f64| y0 + (y1 - y0) * (k as f64 + f) / substeps as f64;
            let add = |s: [f64; 4], d: [f64; 4], w: f64| std::array::from_fn(|i| s[i] + w * d[i]);
            let k1 = derivative(s, at(0.0));
            let k2 = derivative(add(s, k1, 0.5 * h), at(0.5));
            let k3 = derivative(add(s, k2, 0.5 * h), at(0.5));
            let k4 = derivative(add(s, k3, h), at(1.0));
            s = std::array::from_fn(|i| {
                s[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            });
        }
        let rectified = (s[1] - s[3]).abs() / V;
        let seg = (((j as f64 + 0.5 * b as f64) * dx) / segment_m).floor() as usize;
        if sums.len() <= seg {
            sums.resize(seg + 1, 0.0);
            counts.resize(seg + 1, 0.0);
        }
        sums[seg] += rectified;
        counts[seg] += 1.0;
        total += rectified;
        steps += 1.0;
    }
    let per: Vec<f64> = sums
        .iter()
        .zip(&counts)
        .map(|(s, n)| 1000.0 * s / n)
        .collect();
    (per, 1000.0 * total / steps)
}

#[test]
fn iri_agrees_with_an_rk4_of_the_golden_car_in_elevation_form() {
    for dx in [0.05, 0.1, 0.25] {
        let z = test_road(600.0, dx);
        let report = iri_profile(&z, dx, 0.0, 100.0).unwrap();
        let (rk4, whole) = rk4_iri(&z, dx, 100.0, 16);
        assert_eq!(report.segments.len(), 6);
        let mut worst: f64 = 0.0;
        for (seg, r) in report.segments.iter().zip(&rk4) {
            assert!(seg.iri_m_per_km > 0.5, "a C/D road is rough: {seg:?}");
            worst = worst.max((seg.iri_m_per_km / r - 1.0).abs());
        }
        let whole_err = (report.summary.iri_m_per_km / whole - 1.0).abs();
        println!(
            "dx {dx} m: IRI {:.4} m/km, RK4 {whole:.4} m/km; worst segment {:.2e} %, whole {:.2e} %",
            report.summary.iri_m_per_km,
            100.0 * worst,
            100.0 * whole_err
        );
        assert!(
            worst < 0.005 && whole_err < 0.005,
            "dx {dx}: {worst} {whole_err}"
        );
    }
}

/// Analytic IRI of a sinusoid of wavelength `lambda` and amplitude `a` in steady state: the
/// moving-average slope amplitude a·k·sinc(πB/λ), times the gain of the suspension stroke
/// d = z_s − z_u to the road, |H(iω)| with H(s) = −k1 s² / ((mu s² + k1)(s² + c s + k2) +
/// s²(c s + k2)) at ω = 2πV/λ, times the mean of |sin|, 2/π; ×1000 for m/km.
fn analytic_iri(lambda: f64, a: f64, base_m: f64) -> f64 {
    let k = 2.0 * PI / lambda;
    let s = Complex::new(0.0, k * V);
    let den = (MU * s * s + K1) * (s * s + C * s + K2) + s * s * (C * s + K2);
    let h = (-K1 * s * s / den).norm();
    let u = PI * base_m / lambda;
    1000.0 * (2.0 / PI) * h * a * k * u.sin() / u
}

#[test]
fn iri_of_sinusoids_matches_the_analytic_steady_state() {
    let dx = 0.01;
    let base_m = base_samples(dx) as f64 * dx;
    assert!((base_m - 0.25).abs() < 1e-12);
    let mut peak: (f64, f64) = (0.0, 0.0);
    for lambda in [0.5f64, 1.0, 1.3, 2.4, 5.0, 10.0, 15.4, 30.0, 60.0] {
        let a = 0.002;
        // Segments of whole periods, the first two skipped (start transient).
        let periods = (100.0 / lambda).ceil();
        let segment = periods * lambda;
        let n = (5.0 * segment / dx).round() as usize;
        let z: Vec<f64> = (0..=n)
            .map(|i| a * (2.0 * PI * i as f64 * dx / lambda + 0.3).sin())
            .collect();
        let report = iri_profile(&z, dx, 0.0, segment).unwrap();
        let expected = analytic_iri(lambda, a, base_m);
        for seg in &report.segments[2..4] {
            let err = seg.iri_m_per_km / expected - 1.0;
            println!(
                "λ {lambda:5.1} m: IRI {:.5} m/km, analytic {expected:.5} m/km, {:+.3} %",
                seg.iri_m_per_km,
                100.0 * err
            );
            assert!(err.abs() < 0.005, "λ {lambda}: {err}");
        }
        if expected / (a * 2.0 * PI / lambda) > peak.1 {
            peak = (lambda, expected / (a * 2.0 * PI / lambda));
        }
    }
    // The IRI's slope gain peaks near 2.4 m (axle hop at 80 km/h), as TP 46 describes.
    assert_eq!(peak.0, 2.4, "{peak:?}");
}

/// State-transition coefficients printed in World Bank Technical Paper 46 (Sayers, Gillespie &
/// Paterson 1986) for the 0.25 m, 0.1 m and 0.05 m sample intervals, row by row, then PR; the
/// same numbers are reproduced by the open-source IRI implementations that cite the paper (e.g.
/// vsimko/rroad `IRI_COEF_250`/`IRI_COEF_100`, michalsorel/iri `iri.m`).
const PUBLISHED: [(f64, [f64; 16], [f64; 4]); 3] = [
    (
        0.25,
        [
            0.9966071,
            1.091514e-2,
            -2.083274e-3,
            3.190145e-4,
            -0.5563044,
            0.9438768,
            -0.8324718,
            5.064701e-2,
            2.153176e-2,
            2.126763e-3,
            0.7508714,
            8.221888e-3,
            3.335013,
            0.3376467,
            -39.12762,
            0.4347564,
        ],
        [5.476107e-3, 1.388776, 0.2275968, 35.79262],
    ),
    (
        0.1,
        [
            0.9994014,
            4.442351e-3,
            2.188854e-4,
            5.72179e-5,
            -0.2570548,
            0.975036,
            7.966216e-3,
            2.458427e-2,
            3.960378e-3,
            3.814527e-4,
            0.9548048,
            4.055587e-3,
            1.687312,
            0.1638951,
            -19.34264,
            0.7948701,
        ],
        [3.793992e-4, 0.2490886, 4.123478e-2, 17.65532],
    ),
    (
        0.05,
        [
            0.9998452,
            2.235208e-3,
            1.062545e-4,
            1.476399e-5,
            -0.1352583,
            0.9870245,
            7.098568e-2,
            1.292695e-2,
            1.030173e-3,
            9.842664e-5,
            0.9882941,
            2.143501e-3,
            0.8983268,
            8.617964e-2,
            -10.2297,
            0.9031446,
        ],
        [4.858894e-5, 6.427258e-2, 1.067582e-2, 9.331372],
    ),
];

#[test]
fn state_transition_matches_the_coefficients_published_in_tp46() {
    for (dx, st, pr) in PUBLISHED {
        let d = Discretisation::new(dx).unwrap();
        let ours = (0..16)
            .map(|i| d.st[(i / 4, i % 4)])
            .chain(d.pr.iter().copied());
        let (mut worst_rel, mut worst_abs): (f64, f64) = (0.0, 0.0);
        for (i, (mine, p)) in ours.zip(st.iter().chain(&pr)).enumerate() {
            let diff = (mine - p).abs();
            worst_rel = worst_rel.max(diff / p.abs());
            worst_abs = worst_abs.max(diff);
            // Seven significant digits are printed (rounding ≤ 5e-7 relative); the original
            // program ran in single precision, whose cancellation in PR = A⁻¹(ST − I)B leaves
            // a few 1e-7 absolute on the small entries (PR[0]: 5.476206e-3 here at 0.25 m
            // against 5.476107e-3 printed, 3.796768e-4 at 0.1 m against 3.793992e-4).
            assert!(
                diff <= 1e-6 * p.abs() + 5e-7,
                "dx {dx}, coefficient {i}: {mine} vs published {p}"
            );
        }
        println!(
            "dx {dx} m: largest difference to TP 46 {worst_rel:.1e} relative, {worst_abs:.1e} absolute"
        );
    }
}

#[test]
fn streaming_and_batch_give_the_same_segments() {
    let dx = 0.05;
    let z = test_road(350.0, dx);
    let batch = iri_profile(&z, dx, 12.0, 100.0).unwrap();
    let mut meter = IriMeter::new(dx, 12.0, 100.0).unwrap();
    let mut streamed = Vec::new();
    for &v in &z {
        meter.push(v, &mut |s| streamed.push(s)).unwrap();
    }
    let summary = meter.finish().unwrap();
    streamed.extend(summary.last_segment);
    assert_eq!(streamed, batch.segments);
    assert_eq!(summary, batch.summary);
    assert_eq!(streamed.len(), 4, "3 × 100 m and the 50 m tail");
    assert_eq!(streamed[3].end_m, 362.0);
}
