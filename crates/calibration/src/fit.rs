//! Fitting d = f(s) from calibration pairs (s_i, d_i): least squares solved by SVD (no inverse
//! of ΦᵀΦ), orders k = 1 and 2, for the seed paper's basis (d = wᵀφ(s)) and the inverse basis
//! (1/d = wᵀφ(s)); the model is chosen by leave-one-out cross-validation on the distance.

use nalgebra::{DMatrix, DVector};
use serde::Serialize;

use polecam::geometry::{DistanceBasis, DistanceModel};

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
                let (si, di): (Vec<f64>, Vec<f64>) =
                    s.iter().zip(d).enumerate().filter(|(j, _)| *j != i).map(|(_, (a, b))| (*a, *b)).unzip();
                let wi = lstsq(&si, &target(&di), order)?;
                se += (eval(basis, &wi, s[i]) - d[i]).powi(2);
            }
            Some((se / s.len() as f64).sqrt())
        })
        .flatten();
    let (s_min, s_max) = s.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
    let monotonic = DistanceModel::new(w.clone(), order, s_min, s_max)
        .map(|m| m.with_basis(basis).is_increasing())
        .unwrap_or(false);
    Some(FitResult { basis, order, coefficients: w, residuals_m, rmse_m, max_abs_m, loo_rmse_m, monotonic })
}

/// A ground-plane homography fitted to (pixel, East/North) pairs, with its errors.
#[derive(Debug, Clone, Serialize)]
pub struct HomographyFit {
    pub h: [[f64; 3]; 3],
    pub w_sign: f64,
    /// Ground-position residuals (m) per point, and their RMSE.
    pub residuals_m: Vec<f64>,
    pub rmse_m: f64,
    /// Leave-one-out: ground-position RMSE, and the RMSE of its component along `along_dir`.
    pub loo_rmse_m: f64,
    pub loo_along_rmse_m: f64,
}

/// Normalised DLT (Hartley & Zisserman, Multiple View Geometry, 2nd ed., Algorithm 4.2): both
/// point sets moved to their centroid and scaled to a mean distance of √2, the 2n×9 system
/// solved by SVD, the result de-normalised. `None` when the points cannot determine it (fewer
/// than 4, or collinear on the ground or in the image).
pub fn homography_dlt(pixels: &[(f64, f64)], ground: &[(f64, f64)]) -> Option<[[f64; 3]; 3]> {
    let n = pixels.len();
    if n < 4 || ground.len() != n {
        return None;
    }
    let normaliser = |p: &[(f64, f64)]| -> Option<nalgebra::Matrix3<f64>> {
        let (cx, cy) = p.iter().fold((0.0, 0.0), |a, q| (a.0 + q.0, a.1 + q.1));
        let (cx, cy) = (cx / n as f64, cy / n as f64);
        let mean = p.iter().map(|q| (q.0 - cx).hypot(q.1 - cy)).sum::<f64>() / n as f64;
        if !(mean > 1e-9) {
            return None;
        }
        let k = std::f64::consts::SQRT_2 / mean;
        Some(nalgebra::Matrix3::new(k, 0.0, -k * cx, 0.0, k, -k * cy, 0.0, 0.0, 1.0))
    };
    let (tp, tg) = (normaliser(pixels)?, normaliser(ground)?);
    let apply = |t: &nalgebra::Matrix3<f64>, q: (f64, f64)| (t[(0, 0)] * q.0 + t[(0, 2)], t[(1, 1)] * q.1 + t[(1, 2)]);
    let mut a = DMatrix::<f64>::zeros(2 * n, 9);
    for i in 0..n {
        let (x, y) = apply(&tp, pixels[i]);
        let (u, v) = apply(&tg, ground[i]);
        let r = [[x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, -u], [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y, -v]];
        for (k, row) in r.iter().enumerate() {
            for (j, val) in row.iter().enumerate() {
                a[(2 * i + k, j)] = *val;
            }
        }
    }
    // The null vector of A: the right singular vector of the smallest singular value (of AᵀA,
    // to have a square matrix whatever n).
    let ata = a.transpose() * &a;
    let eig = nalgebra::SymmetricEigen::new(ata);
    let (imin, _) = eig.eigenvalues.iter().enumerate().min_by(|x, y| x.1.total_cmp(y.1))?;
    let sorted: Vec<f64> = {
        let mut e: Vec<f64> = eig.eigenvalues.iter().map(|v| v.abs()).collect();
        e.sort_by(f64::total_cmp);
        e
    };
    // A second (near-)null vector means a degenerate configuration (collinear points).
    if sorted[1] < 1e-10 * sorted[8] {
        return None;
    }
    let hv = eig.eigenvectors.column(imin);
    let hn = nalgebra::Matrix3::new(hv[0], hv[1], hv[2], hv[3], hv[4], hv[5], hv[6], hv[7], hv[8]);
    let h = tg.try_inverse()? * hn * tp;
    let s = h[(2, 2)];
    let scale = if s.abs() > 1e-12 { s } else { h.norm() };
    let h = h / scale;
    let out = [[h[(0, 0)], h[(0, 1)], h[(0, 2)]], [h[(1, 0)], h[(1, 1)], h[(1, 2)]], [h[(2, 0)], h[(2, 1)], h[(2, 2)]]];
    out.iter().flatten().all(|v| v.is_finite()).then_some(out)
}

fn apply_h(h: &[[f64; 3]; 3], p: (f64, f64)) -> ((f64, f64), f64) {
    let w = h[2][0] * p.0 + h[2][1] * p.1 + h[2][2];
    (((h[0][0] * p.0 + h[0][1] * p.1 + h[0][2]) / w, (h[1][0] * p.0 + h[1][1] * p.1 + h[1][2]) / w), w)
}

/// Fits the homography and scores it: in-sample residuals and leave-one-out errors, the
/// latter also along the unit road direction `along_dir`.
pub fn fit_homography(pixels: &[(f64, f64)], ground: &[(f64, f64)], along_dir: (f64, f64)) -> Option<HomographyFit> {
    let h = homography_dlt(pixels, ground)?;
    let residuals_m: Vec<f64> = pixels
        .iter()
        .zip(ground)
        .map(|(p, g)| {
            let (q, _) = apply_h(&h, *p);
            (q.0 - g.0).hypot(q.1 - g.1)
        })
        .collect();
    let w_sign = apply_h(&h, pixels[0]).1.signum();
    if pixels.iter().any(|p| apply_h(&h, *p).1.signum() != w_sign) {
        return None; // points on both sides of the horizon: not a view of one plane
    }
    let rmse_m = (residuals_m.iter().map(|r| r * r).sum::<f64>() / residuals_m.len() as f64).sqrt();
    let (mut se, mut se_along, mut k) = (0.0, 0.0, 0usize);
    for i in 0..pixels.len() {
        let keep =
            |v: &[(f64, f64)]| v.iter().enumerate().filter(|(j, _)| *j != i).map(|(_, q)| *q).collect::<Vec<_>>();
        let Some(hi) = homography_dlt(&keep(pixels), &keep(ground)) else { continue };
        let (q, _) = apply_h(&hi, pixels[i]);
        let (de, dn) = (q.0 - ground[i].0, q.1 - ground[i].1);
        se += de * de + dn * dn;
        se_along += (de * along_dir.0 + dn * along_dir.1).powi(2);
        k += 1;
    }
    if k == 0 {
        return None;
    }
    Some(HomographyFit {
        h,
        w_sign,
        residuals_m,
        rmse_m,
        loo_rmse_m: (se / k as f64).sqrt(),
        loo_along_rmse_m: (se_along / k as f64).sqrt(),
    })
}

/// The straight road line through points on the ground by total least squares: (a point on
/// it, its unit direction). `None` for fewer than two distinct points.
pub fn road_line_tls(points: &[(f64, f64)]) -> Option<((f64, f64), (f64, f64))> {
    let n = points.len() as f64;
    if points.len() < 2 {
        return None;
    }
    let (cx, cy) = points.iter().fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in points {
        let (dx, dy) = (p.0 - cx, p.1 - cy);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    if sxx + syy < 1e-9 {
        return None;
    }
    // Principal axis of the scatter matrix.
    let theta = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    Some(((cx, cy), (theta.cos(), theta.sin())))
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
        let quad: Vec<f64> =
            s.iter().enumerate().map(|(i, &x)| 5.0 + 0.05 * x + 0.002 * x * x + noise(i, 0.3)).collect();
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
    fn homography_of_a_pinhole_camera_over_a_flat_road() {
        // An independent pinhole: camera 6 m up, pitched 8° down, f = 800 px, 1280x720, looking
        // north; ground points in three lanes from 8 to 120 m.
        let (f, cu, cv, hgt, pitch) = (800.0, 640.0, 360.0, 6.0, 8f64.to_radians());
        let project = |e: f64, n: f64| {
            // Camera frame: x right (East), y down, z forward.
            let (y0, z0) = (hgt, n);
            let y = y0 * pitch.cos() - z0 * pitch.sin();
            let z = y0 * pitch.sin() + z0 * pitch.cos();
            (cu + f * e / z, cv + f * y / z)
        };
        let mut px = Vec::new();
        let mut gr = Vec::new();
        for (i, n) in [8.0, 15.0, 25.0, 40.0, 60.0, 80.0, 100.0, 120.0].iter().enumerate() {
            for e in [0.5, 4.0, 7.5] {
                px.push(project(e, *n));
                gr.push((e + noise(i, 0.02), *n + noise(i + 7, 0.05)));
            }
        }
        let fit = fit_homography(&px, &gr, (0.0, 1.0)).unwrap();
        assert!(fit.rmse_m < 0.1 && fit.loo_along_rmse_m < 0.3, "{fit:?}");
        // A point not used in the fit, 140 m out in the middle lane.
        let (q, w) = apply_h(&fit.h, project(4.0, 140.0));
        assert!(w.signum() == fit.w_sign && (q.1 - 140.0).abs() < 2.0 && (q.0 - 4.0).abs() < 0.2, "{q:?}");
        // One lane only: collinear on the ground, refused.
        let one: Vec<usize> = (0..px.len()).step_by(3).collect();
        let p1: Vec<_> = one.iter().map(|&i| px[i]).collect();
        let g1: Vec<_> = one.iter().map(|&i| (0.5, gr[i].1)).collect();
        assert!(homography_dlt(&p1, &g1).is_none());
        let ((_, _), dir) = road_line_tls(&[(0.0, 0.0), (1.0, 10.0), (2.0, 20.0)]).unwrap();
        assert!((dir.0.abs() - 0.0995).abs() < 1e-3, "{dir:?}");
    }

    #[test]
    fn degenerate_points_are_refused() {
        assert!(
            fit(&[5.0, 5.0, 5.0, 5.0], &[1.0, 2.0, 3.0, 4.0], DistanceBasis::Polynomial, 1).is_none(),
            "all s equal"
        );
        assert!(
            fit(&[1.0, 2.0], &[1.0, 2.0], DistanceBasis::Polynomial, 2).is_none(),
            "fewer points than coefficients"
        );
        let s: Vec<f64> = (0..10).map(|i| i as f64).collect();
        let falling: Vec<f64> = s.iter().map(|x| 50.0 - 2.0 * x).collect();
        assert!(!fit(&s, &falling, DistanceBasis::Polynomial, 1).unwrap().monotonic);
        assert!(choose(&candidates(&s, &falling)).is_none());
    }
}
