//! Fitting d = f(s) from calibration pairs (s_i, d_i): least squares solved by SVD (no inverse
//! of ΦᵀΦ), orders k = 1 and 2, for the seed paper's basis (d = wᵀφ(s)) and the inverse basis
//! (1/d = wᵀφ(s)); the model is chosen by leave-one-out cross-validation on the distance.

use nalgebra::{DMatrix, DVector};
use serde::Serialize;

use crate::geometry::{DistanceBasis, DistanceModel};

#[derive(Debug, Clone, Serialize)]
pub struct FitResult {
    pub basis: DistanceBasis,
    pub order: usize,
    pub coefficients: Vec<f64>,
    /// Distance residuals (fit − measured) per point, metres.
    pub residuals_m: Vec<f64>,
    pub rmse_m: f64,
    pub max_abs_m: f64,
    /// Leave-one-out RMSE of the distance, metres (None with too few points).
    pub loo_rmse_m: Option<f64>,
    /// Whether d grows with s over the calibrated range.
    pub monotonic: bool,
}

/// Least squares of y on φ(s) = (1, s/scale, …) by SVD; coefficients back in s units.
fn lstsq(s: &[f64], y: &[f64], order: usize) -> Option<Vec<f64>> {
    let scale = s.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1.0);
    let n = s.len();
    let phi = DMatrix::from_fn(n, order + 1, |i, j| (s[i] / scale).powi(j as i32));
    let b = DVector::from_column_slice(y);
    let svd = phi.svd(true, true);
    // Rank check: a basis the points cannot pin down (e.g. all s equal) is refused.
    let sv = &svd.singular_values;
    if sv.iter().cloned().fold(f64::INFINITY, f64::min) < 1e-9 * sv.iter().cloned().fold(0.0, f64::max) {
        return None;
    }
    let w = svd.solve(&b, 1e-12).ok()?;
    Some((0..=order).map(|j| w[j] / scale.powi(j as i32)).collect())
}

fn eval(basis: DistanceBasis, w: &[f64], s: f64) -> f64 {
    let p = w.iter().rev().fold(0.0, |acc, c| acc * s + c);
    match basis {
        DistanceBasis::Polynomial => p,
        DistanceBasis::Inverse => {
            if p > 1e-12 {
                1.0 / p
            } else {
                f64::INFINITY
            }
        }
    }
}

/// Fits one model. `None` when the points cannot determine it (rank deficient, or d ≤ 0 for
/// the inverse basis).
pub fn fit(s: &[f64], d: &[f64], basis: DistanceBasis, order: usize) -> Option<FitResult> {
    if s.len() < order + 1 || (basis == DistanceBasis::Inverse && d.iter().any(|&x| x <= 0.0)) {
        return None;
    }
    let target = |d: &[f64]| -> Vec<f64> {
        match basis {
            DistanceBasis::Polynomial => d.to_vec(),
            DistanceBasis::Inverse => d.iter().map(|x| 1.0 / x).collect(),
        }
    };
    let w = lstsq(s, &target(d), order)?;
    let residuals_m: Vec<f64> = s.iter().zip(d).map(|(&si, &di)| eval(basis, &w, si) - di).collect();
    let rmse_m = (residuals_m.iter().map(|r| r * r).sum::<f64>() / residuals_m.len() as f64).sqrt();
    let max_abs_m = residuals_m.iter().fold(0.0f64, |m, r| m.max(r.abs()));
    // Leave one out: refit without point i, predict it.
    let loo_rmse_m = (s.len() >= order + 2)
        .then(|| {
            let mut se = 0.0;
            for i in 0..s.len() {
                let (si, di): (Vec<f64>, Vec<f64>) = s.iter().zip(d).enumerate().filter(|(j, _)| *j != i).map(|(_, (a, b))| (*a, *b)).unzip();
                let wi = lstsq(&si, &target(&di), order)?;
                se += (eval(basis, &wi, s[i]) - d[i]).powi(2);
            }
            Some((se / s.len() as f64).sqrt())
        })
        .flatten();
    let (s_min, s_max) = s.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
    let monotonic = DistanceModel::new(w.clone(), order, s_min, s_max).map(|m| m.with_basis(basis).is_increasing()).unwrap_or(false);
    Some(FitResult { basis, order, coefficients: w, residuals_m, rmse_m, max_abs_m, loo_rmse_m, monotonic })
}

/// All four candidates (polynomial/inverse × k = 1, 2) that could be fitted.
pub fn candidates(s: &[f64], d: &[f64]) -> Vec<FitResult> {
    [DistanceBasis::Polynomial, DistanceBasis::Inverse]
        .into_iter()
        .flat_map(|b| (1..=2).filter_map(move |k| fit(s, d, b, k)))
        .collect()
}

/// The chosen model: the smallest LOO-CV error among monotonic fits; a simpler model (k = 1,
/// then the paper's basis) wins unless a richer one is better by more than 5 %.
pub fn choose(cands: &[FitResult]) -> Option<&FitResult> {
    let mut ok: Vec<&FitResult> = cands.iter().filter(|c| c.monotonic && c.loo_rmse_m.is_some()).collect();
    ok.sort_by_key(|c| (c.order, c.basis != DistanceBasis::Polynomial));
    let mut best: Option<&FitResult> = None;
    for c in ok {
        match best {
            None => best = Some(c),
            Some(b) if c.loo_rmse_m.unwrap() < 0.95 * b.loo_rmse_m.unwrap() => best = Some(c),
            _ => {}
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic noise in [-a, a].
    fn noise(i: usize, a: f64) -> f64 {
        let x = ((i as f64 * 12.9898).sin() * 43_758.545).rem_euclid(1.0);
        (x * 2.0 - 1.0) * a
    }

    #[test]
    fn recovers_known_coefficients_from_noisy_points() {
        let s: Vec<f64> = (0..40).map(|i| i as f64 * 7.5).collect();
        let d: Vec<f64> = s.iter().enumerate().map(|(i, &x)| 4.0 + 0.12 * x + 0.0006 * x * x + noise(i, 0.2)).collect();
        let f = fit(&s, &d, DistanceBasis::Polynomial, 2).unwrap();
        assert!((f.coefficients[0] - 4.0).abs() < 0.2, "{:?}", f.coefficients);
        assert!((f.coefficients[1] - 0.12).abs() < 0.005);
        assert!((f.coefficients[2] - 0.0006).abs() < 0.00002);
        assert!(f.rmse_m < 0.2 && f.monotonic);
    }

    #[test]
    fn model_selection_by_loo() {
        let s: Vec<f64> = (0..25).map(|i| i as f64 * 10.0).collect();
        let lin: Vec<f64> = s.iter().enumerate().map(|(i, &x)| 5.0 + 0.3 * x + noise(i, 0.3)).collect();
        let c = candidates(&s, &lin);
        let best = choose(&c).unwrap();
        assert_eq!((best.basis, best.order), (DistanceBasis::Polynomial, 1), "linear data → k = 1");
        let quad: Vec<f64> = s.iter().enumerate().map(|(i, &x)| 5.0 + 0.05 * x + 0.002 * x * x + noise(i, 0.3)).collect();
        let c = candidates(&s, &quad);
        let best = choose(&c).unwrap();
        assert_eq!(best.order, 2, "quadratic data → k = 2");
        assert_eq!(best.basis, DistanceBasis::Polynomial);
        // Pinhole perspective: 1/d linear in s → the inverse basis wins.
        let pin: Vec<f64> = s.iter().map(|&x| 968.0 / (260.0 - 0.9 * x)).collect();
        let best = choose(&candidates(&s, &pin)).unwrap().clone();
        assert_eq!(best.basis, DistanceBasis::Inverse);
    }

    #[test]
    fn degenerate_points_are_refused() {
        assert!(fit(&[5.0, 5.0, 5.0, 5.0], &[1.0, 2.0, 3.0, 4.0], DistanceBasis::Polynomial, 1).is_none(), "all s equal");
        assert!(fit(&[1.0, 2.0], &[1.0, 2.0], DistanceBasis::Polynomial, 2).is_none(), "fewer points than coefficients");
        let s: Vec<f64> = (0..10).map(|i| i as f64).collect();
        let falling: Vec<f64> = s.iter().map(|x| 50.0 - 2.0 * x).collect();
        assert!(!fit(&s, &falling, DistanceBasis::Polynomial, 1).unwrap().monotonic);
        assert!(choose(&candidates(&s, &falling)).is_none());
    }
}
