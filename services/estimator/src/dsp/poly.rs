//! Polynomials in z⁻¹, their roots, and the Bezout (Diophantine) equation of eq. (3).
//!
//! A polynomial is a coefficient slice `p` with `p[i]` the coefficient of z⁻ⁱ, the convention
//! of eqs. (1)–(3): `A = [1, a1, …, a_nA]`, `B = [0, b1, …, b_nB]`. These helpers run at
//! design time (building an observer, identifying a model), so they return `Vec`s; nothing
//! here is on the per-sample path.
//!
//! Design choices:
//! - **Roots** are the roots in the z-plane of z^n·p(z⁻¹), n = the degree of `p` after trailing
//!   zeros are trimmed; leading zeros of `p` (a pure delay such as B's b0 = 0) are factors z^-k
//!   with no finite root and are dropped. They are the eigenvalues of the companion matrix
//!   (nalgebra's real Schur form, with an iteration cap so that it cannot hang), each polished
//!   by a few Newton steps on the polynomial itself.
//! - **Bezout** (eq. 3): the minimal solution with deg S0 = nB + d − 1 and deg R0 = nA − 1 is a
//!   square Sylvester system of nA + nB + d − 1 equations; it is singular exactly when A and
//!   z^-d B share a root, which is reported as [`EstimatorError::Numerical`] (judged by the
//!   singular values, not by a failed pivot, so near-common roots are caught too).
//! - **P** (docs/paper.md #7, the paper does not give it): the model's own poles, each complex pair
//!   damped to at least `pole_min_damping` at the same natural frequency (mapped through
//!   s = ln z, so no sample time is needed), times auxiliary real poles at `aux_pole` up to the
//!   degree nA + nB + d − 1 of the minimal Bezout solution. Keeping the natural frequencies
//!   keeps the virtual loop as fast as the car, and raising the damping removes the lightly
//!   damped wheel/body resonances from the adaptation filters B/P and S0/P.

use nalgebra::{Complex, DMatrix, DVector, Schur};

use crate::error::{EstimatorError, Result};

/// Complex number type used for roots and frequency responses.
pub type C64 = Complex<f64>;

/// Product a·b.
pub fn mul(a: &[f64], b: &[f64]) -> Vec<f64> {
    if a.is_empty() || b.is_empty() {
        return Vec::new();
    }
    let mut out = vec![0.0; a.len() + b.len() - 1];
    for (i, &ai) in a.iter().enumerate() {
        for (j, &bj) in b.iter().enumerate() {
            out[i + j] += ai * bj;
        }
    }
    out
}

/// Sum a + b (length of the longer one).
pub fn add(a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; a.len().max(b.len())];
    for (i, &x) in a.iter().enumerate() {
        out[i] += x;
    }
    for (i, &x) in b.iter().enumerate() {
        out[i] += x;
    }
    out
}

/// p multiplied by z^-k (k leading zeros prepended).
pub fn delay(p: &[f64], k: usize) -> Vec<f64> {
    let mut out = vec![0.0; k];
    out.extend_from_slice(p);
    out
}

/// p(z⁻¹) = Σ p_i z^-i evaluated at the complex point `z` (Horner in z⁻¹).
pub fn eval(p: &[f64], z: C64) -> C64 {
    let zi = C64::new(1.0, 0.0) / z;
    p.iter()
        .rev()
        .fold(C64::new(0.0, 0.0), |acc, &c| acc * zi + C64::new(c, 0.0))
}

/// p(e^{-jω}) with ω = 2π·f/fs: the frequency response of the FIR p at `freq_hz`.
pub fn eval_at_freq(p: &[f64], freq_hz: f64, sample_rate_hz: f64) -> C64 {
    let w = std::f64::consts::TAU * freq_hz / sample_rate_hz;
    eval(p, C64::from_polar(1.0, w))
}

/// p with trailing (highest-power) coefficients of magnitude ≤ `tol` removed.
pub fn trim(p: &[f64], tol: f64) -> &[f64] {
    let mut n = p.len();
    while n > 0 && p[n - 1].abs() <= tol {
        n -= 1;
    }
    &p[..n]
}

/// Roots in the z-plane of z^n·p(z⁻¹) (see the module docs for the handling of leading and
/// trailing zeros). Errors on non-finite coefficients or a Schur failure.
pub fn roots(p: &[f64]) -> Result<Vec<C64>> {
    if p.iter().any(|x| !x.is_finite()) {
        return Err(EstimatorError::Numerical(
            "polynomial has non-finite coefficients".into(),
        ));
    }
    let p = trim(p, 0.0);
    let lead = p.iter().take_while(|&&x| x == 0.0).count();
    let q = &p[lead.min(p.len())..];
    // q[0] z^m + q[1] z^(m-1) + … + q[m]: companion matrix of the monic version.
    let m = q.len().saturating_sub(1);
    if m == 0 {
        return Ok(Vec::new());
    }
    let c0 = q[0];
    let mut comp = DMatrix::<f64>::zeros(m, m);
    for j in 0..m {
        comp[(0, j)] = -q[j + 1] / c0;
    }
    for i in 1..m {
        comp[(i, i - 1)] = 1.0;
    }
    if comp.iter().any(|x| !x.is_finite()) {
        return Err(EstimatorError::Numerical(
            "root finding: leading coefficient too small (companion matrix overflows)".into(),
        ));
    }
    let schur = Schur::try_new(comp, f64::EPSILON, 10_000).ok_or_else(|| {
        EstimatorError::Numerical("root finding: Schur iteration did not converge".into())
    })?;
    let eig = schur.complex_eigenvalues();
    let mut out: Vec<C64> = eig.iter().map(|&z| polish_root(q, z)).collect();
    // Deterministic order: by argument then modulus (conjugates adjacent, upper first).
    out.sort_by(|a, b| {
        b.im.abs()
            .total_cmp(&a.im.abs())
            .then(a.re.total_cmp(&b.re))
            .then(b.im.total_cmp(&a.im))
    });
    Ok(out)
}

/// A few Newton steps on the z-polynomial `q` (descending powers of z), kept only if they
/// reduce the residual: the companion eigenvalues are accurate to ~1e-8 for clustered roots.
fn polish_root(q: &[f64], z0: C64) -> C64 {
    let horner = |z: C64| {
        let mut v = C64::new(0.0, 0.0);
        let mut dv = C64::new(0.0, 0.0);
        for &c in q {
            dv = dv * z + v;
            v = v * z + C64::new(c, 0.0);
        }
        (v, dv)
    };
    let mut z = z0;
    let (mut v, _) = horner(z);
    for _ in 0..4 {
        let (vz, dv) = horner(z);
        if dv.norm() == 0.0 || !dv.norm().is_finite() {
            break;
        }
        let zn = z - vz / dv;
        let (vn, _) = horner(zn);
        if vn.norm() < v.norm() && zn.re.is_finite() && zn.im.is_finite() {
            z = zn;
            v = vn;
        } else {
            break;
        }
    }
    // Real polynomials: snap tiny imaginary parts produced by rounding.
    if z.im.abs() < 1e-13 * z.norm().max(1.0) {
        z.im = 0.0;
    }
    z
}

/// Largest root modulus of `p` (0 when it has no roots). Used as the stability margin of A.
pub fn max_root_modulus(p: &[f64]) -> Result<f64> {
    Ok(roots(p)?.iter().map(|z| z.norm()).fold(0.0, f64::max))
}

/// Monic polynomial in z⁻¹ with the given roots (complex roots must come in conjugate pairs;
/// the imaginary parts of the product are discarded).
pub fn from_roots(rs: &[C64]) -> Vec<f64> {
    let mut acc = vec![C64::new(1.0, 0.0)];
    for &r in rs {
        let mut next = vec![C64::new(0.0, 0.0); acc.len() + 1];
        for (i, &c) in acc.iter().enumerate() {
            next[i] += c;
            next[i + 1] -= c * r;
        }
        acc = next;
    }
    acc.iter().map(|c| c.re).collect()
}

/// Minimal solution (S0, R0) of the Bezout equation (3), A·S0 + z^-d B·R0 = P.
///
/// `a` is monic of degree nA, `b = [0, b1, …, b_nB]` (b0 = 0), `d` the extra delay, `p` monic
/// of degree ≤ nA + nB + d − 1. Returns S0 monic of degree nB + d − 1 and R0 of degree nA − 1.
pub fn bezout(a: &[f64], b: &[f64], d: usize, p: &[f64]) -> Result<(Vec<f64>, Vec<f64>)> {
    let n_a = a.len().saturating_sub(1);
    let n_b = b.len().saturating_sub(1);
    if n_a == 0 || a[0] != 1.0 {
        return Err(EstimatorError::Numerical(
            "Bezout: A must be monic of degree >= 1".into(),
        ));
    }
    if n_b == 0 || b[0] != 0.0 {
        return Err(EstimatorError::Numerical(
            "Bezout: B must have b0 = 0 and degree >= 1".into(),
        ));
    }
    if p.first() != Some(&1.0) {
        return Err(EstimatorError::Numerical("Bezout: P must be monic".into()));
    }
    if a.iter().chain(b).chain(p).any(|x| !x.is_finite()) {
        return Err(EstimatorError::Numerical(
            "Bezout: non-finite coefficients".into(),
        ));
    }
    let bd = delay(b, d); // z^-d B, degree nB + d, bd[0] = 0
    let n_s = n_b + d - 1; // unknowns s1..s_nS
    let n_r = n_a; // unknowns r0..r_{nA-1}
    let n = n_s + n_r; // = nA + nB + d - 1 equations (powers z^-1 .. z^-n)
    let p = trim(p, 0.0);
    if p.len() > n + 1 {
        return Err(EstimatorError::Numerical(format!(
            "Bezout: deg P = {} exceeds nA + nB + d - 1 = {n}",
            p.len() - 1
        )));
    }
    // Coefficient of z^-i, i = 1..n: Σ_j a[i-j] s_j (j=1..nS) + Σ_j bd[i-j] r_j (j=0..nA-1)
    //   = p_i - a_i  (the s0 = 1 term moved to the right).
    let mut m = DMatrix::<f64>::zeros(n, n);
    let mut rhs = DVector::<f64>::zeros(n);
    for i in 1..=n {
        let row = i - 1;
        for j in 1..=n_s {
            if i >= j && i - j <= n_a {
                m[(row, j - 1)] = a[i - j];
            }
        }
        for j in 0..n_r {
            if i >= j && i - j < bd.len() {
                m[(row, n_s + j)] = bd[i - j];
            }
        }
        rhs[row] = p.get(i).copied().unwrap_or(0.0) - a.get(i).copied().unwrap_or(0.0);
    }
    // Column scaling so the singular-value test does not depend on B's units.
    let mut scale = vec![1.0; n];
    for (j, s) in scale.iter_mut().enumerate() {
        let norm = m.column(j).norm();
        if norm > 0.0 {
            *s = 1.0 / norm;
        }
    }
    for (j, &s) in scale.iter().enumerate() {
        m.column_mut(j).scale_mut(s);
    }
    let svd = m.clone().svd(true, true);
    let smax = svd.singular_values.max();
    let smin = svd.singular_values.min();
    if smin.is_nan() || smin <= 1e-11 * smax {
        return Err(EstimatorError::Numerical(format!(
            "Bezout: A and z^-d B are (nearly) not coprime (singular-value ratio {:.2e})",
            smin / smax
        )));
    }
    let x = svd
        .solve(&rhs, 0.0)
        .map_err(|e| EstimatorError::Numerical(format!("Bezout: {e}")))?;
    let mut s0 = vec![1.0];
    s0.extend((0..n_s).map(|j| x[j] * scale[j]));
    let r0: Vec<f64> = (0..n_r).map(|j| x[n_s + j] * scale[n_s + j]).collect();
    // Verify the identity: a failed solve must not leave silently.
    let lhs = add(&mul(a, &s0), &mul(&bd, &r0));
    let pn: f64 = p.iter().map(|x| x.abs()).sum::<f64>().max(1.0);
    let resid = (0..lhs.len().max(p.len()))
        .map(|i| (lhs.get(i).copied().unwrap_or(0.0) - p.get(i).copied().unwrap_or(0.0)).abs())
        .fold(0.0, f64::max);
    if resid.is_nan() || resid > 1e-8 * pn {
        return Err(EstimatorError::Numerical(format!(
            "Bezout: residual {resid:.2e} too large (ill-conditioned A, B)"
        )));
    }
    Ok((s0, r0))
}

/// The closed-loop polynomial P of eq. (3) chosen as in docs/paper.md #7 (see the module docs).
///
/// Errors with [`EstimatorError::UnstableModel`] if A has a root with |z| ≥ 1, and
/// [`EstimatorError::OutOfRange`] for a damping outside (0, 1] or an aux pole outside [0, 1).
pub fn design_p(
    a: &[f64],
    n_b: usize,
    d: usize,
    pole_min_damping: f64,
    aux_pole: f64,
) -> Result<Vec<f64>> {
    crate::error::check_range(
        "pole_min_damping",
        pole_min_damping,
        1e-3,
        1.0,
        "0.001 ..= 1",
    )?;
    crate::error::check_range("aux_pole", aux_pole, 0.0, 0.99, "0 ..= 0.99")?;
    let poles = roots(a)?;
    let max_mod = poles.iter().map(|z| z.norm()).fold(0.0, f64::max);
    if max_mod >= 1.0 {
        return Err(EstimatorError::UnstableModel {
            max_pole_modulus: max_mod,
            detail: "P is built from the model's poles, which must lie inside the unit circle"
                .into(),
        });
    }
    let mut chosen: Vec<C64> = Vec::with_capacity(poles.len());
    for &z in &poles {
        if z.im.abs() > 0.0 {
            // s·T = ln z; ζ = −Re(sT)/|sT|; keep |sT| (natural frequency), raise ζ.
            let st = z.ln();
            let wn = st.norm();
            let zeta = if wn > 0.0 { -st.re / wn } else { 1.0 };
            if zeta < pole_min_damping && wn > 0.0 {
                let zeta_new = pole_min_damping;
                let wd = wn * (1.0 - zeta_new * zeta_new).max(0.0).sqrt();
                let st_new = C64::new(-zeta_new * wn, wd.copysign(z.im));
                chosen.push(st_new.exp());
            } else {
                chosen.push(z);
            }
        } else {
            chosen.push(z);
        }
    }
    let n_a = a.len().saturating_sub(1);
    let deg = (n_a + n_b + d).saturating_sub(1);
    while chosen.len() < deg {
        chosen.push(C64::new(aux_pole, 0.0));
    }
    Ok(from_roots(&chosen))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn mul_add_eval_agree() {
        let a = [1.0, -0.5, 0.25];
        let b = [0.0, 2.0, 1.0];
        let ab = mul(&a, &b);
        assert_eq!(ab, vec![0.0, 2.0, 0.0, 0.0, 0.25]);
        let z = C64::new(0.3, 0.7);
        let lhs = eval(&ab, z);
        let rhs = eval(&a, z) * eval(&b, z);
        assert!((lhs - rhs).norm() < 1e-12);
        let s = add(&a, &[0.0, 0.0, 0.0, 1.0]);
        assert_eq!(s, vec![1.0, -0.5, 0.25, 1.0]);
    }

    #[test]
    fn roots_of_known_polynomial() {
        // (1 - 0.5 z^-1)(1 - 1.2 cos(1) z^-1 + 0.36 z^-2), i.e. 0.5 and 0.6 e^{±j}.
        let r = [
            C64::new(0.5, 0.0),
            C64::from_polar(0.6, 1.0),
            C64::from_polar(0.6, -1.0),
        ];
        let p = from_roots(&r);
        let mut found = roots(&p).unwrap();
        assert_eq!(found.len(), 3);
        for want in r {
            let (i, _) = found
                .iter()
                .enumerate()
                .min_by(|a, b| (a.1 - want).norm().total_cmp(&(b.1 - want).norm()))
                .unwrap();
            assert!((found[i] - want).norm() < 1e-12, "{:?} vs {want}", found[i]);
            found.remove(i);
        }
        // Leading zeros (delay) have no finite root; trailing zeros do not change the roots.
        let b = [0.0, 0.0, 1.0, -0.5, 0.0];
        let rb = roots(&b).unwrap();
        assert_eq!(rb.len(), 1);
        assert!(close(rb[0].re, 0.5, 1e-14));
        assert!(roots(&[0.0, 0.0]).unwrap().is_empty());
        assert!(roots(&[f64::NAN, 1.0]).is_err());
    }

    #[test]
    fn bezout_identity_holds_and_common_factor_is_refused() {
        let a = from_roots(&[
            C64::from_polar(0.95, 0.3),
            C64::from_polar(0.95, -0.3),
            C64::new(0.7, 0.0),
        ]);
        let b = [0.0, 0.1, 0.05, -0.02];
        for d in 0..3 {
            let p = design_p(&a, 3, d, 0.8, 0.6).unwrap();
            assert_eq!(p.len() - 1, 3 + 3 + d - 1);
            let (s0, r0) = bezout(&a, &b, d, &p).unwrap();
            assert_eq!(s0.len() - 1, 3 + d - 1);
            assert_eq!(r0.len() - 1, 3 - 1);
            assert_eq!(s0[0], 1.0);
            let lhs = add(&mul(&a, &s0), &mul(&delay(&b, d), &r0));
            for i in 0..lhs.len().max(p.len()) {
                let l = lhs.get(i).copied().unwrap_or(0.0);
                let r = p.get(i).copied().unwrap_or(0.0);
                assert!(close(l, r, 1e-12), "d={d} i={i}: {l} vs {r}");
            }
            // Independent check: the identity at random points of the z-plane.
            for k in 0..5 {
                let z = C64::from_polar(0.5 + 0.2 * k as f64, 0.7 * k as f64 + 0.1);
                let l = eval(&a, z) * eval(&s0, z) + eval(&delay(&b, d), z) * eval(&r0, z);
                assert!((l - eval(&p, z)).norm() < 1e-10);
            }
        }
        // B sharing A's real root 0.7: no solution.
        let b_common = mul(&[0.0, 1.0], &[1.0, -0.7]);
        let p = design_p(&a, 2, 0, 0.8, 0.6).unwrap();
        let err = bezout(&a, &b_common, 0, &p).unwrap_err();
        assert!(matches!(err, EstimatorError::Numerical(_)), "{err}");
    }

    #[test]
    fn design_p_raises_damping_and_keeps_natural_frequency() {
        // Lightly damped pair ζ = 0.05 at sT magnitude 0.3.
        let wn = 0.3_f64;
        let zeta = 0.05_f64;
        let st = C64::new(-zeta * wn, wn * (1.0 - zeta * zeta).sqrt());
        let z = st.exp();
        let a = from_roots(&[z, z.conj()]);
        let p = design_p(&a, 2, 0, 0.8, 0.6).unwrap();
        let rp = roots(&p).unwrap();
        assert_eq!(rp.len(), 3);
        let pair: Vec<&C64> = rp.iter().filter(|r| r.im.abs() > 1e-9).collect();
        assert_eq!(pair.len(), 2);
        let s = pair[0].ln();
        assert!(close(s.norm(), wn, 1e-9));
        assert!(close(-s.re / s.norm(), 0.8, 1e-9));
        assert!(rp.iter().any(|r| close(r.re, 0.6, 1e-9) && r.im == 0.0));
        // Unstable A refused.
        let unstable = from_roots(&[C64::new(1.01, 0.0)]);
        assert!(matches!(
            design_p(&unstable, 1, 0, 0.8, 0.6),
            Err(EstimatorError::UnstableModel { .. })
        ));
    }
}
