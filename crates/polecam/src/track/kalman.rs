//! Constant-velocity Kalman filter on (cx, cy, aspect, height), as in SORT/ByteTrack
//! (Wojke et al. 2017, deep_sort/kalman_filter.py): state x = (cx, cy, a, h, vcx, vcy, va, vh),
//! process and measurement noise scaled by the box height. On nalgebra's stack matrices, the
//! same style as the road-space estimator (`geometry/estimator.rs`): nothing is allocated.

use nalgebra::{SMatrix, SVector, Vector4};

type V8 = SVector<f64, 8>;
type M8 = SMatrix<f64, 8, 8>;
type M84 = SMatrix<f64, 8, 4>;

const STD_POSITION: f64 = 1.0 / 20.0;
const STD_VELOCITY: f64 = 1.0 / 160.0;

#[derive(Debug, Clone, PartialEq)]
pub struct KalmanBox {
    pub mean: V8,
    pub cov: M8,
}

/// The standard deviations of (cx, cy, a, h, vcx, vcy, va, vh) for a box of height `h`, with
/// the position and velocity terms scaled by `pos` and `vel` (deep_sort's weights).
fn stds(h: f64, pos: f64, vel: f64) -> V8 {
    V8::from_column_slice(&[
        pos * STD_POSITION * h,
        pos * STD_POSITION * h,
        1e-2,
        pos * STD_POSITION * h,
        vel * STD_VELOCITY * h,
        vel * STD_VELOCITY * h,
        1e-5,
        vel * STD_VELOCITY * h,
    ])
}

impl KalmanBox {
    /// Starts a track from a measurement (cx, cy, a, h) with zero velocity.
    pub fn new(z: [f64; 4]) -> Self {
        let h = z[3].max(1.0);
        let std = stds(h, 2.0, 10.0);
        let mut mean = V8::zeros();
        mean.fixed_rows_mut::<4>(0).copy_from(&Vector4::from(z));
        Self { mean, cov: M8::from_diagonal(&std.component_mul(&std)) }
    }

    /// Predicts one step of `dt` frames ahead (x ← Fx, P ← FPFᵀ + Q), F = [[I, dt I], [0, I]].
    pub fn predict(&mut self, dt: f64) {
        let h = self.mean[3].max(1.0);
        let mut f = M8::identity();
        f.fixed_view_mut::<4, 4>(0, 4).fill_diagonal(dt);
        let q = stds(h, 1.0, 1.0);
        self.mean = f * self.mean;
        self.cov = f * self.cov * f.transpose() + M8::from_diagonal(&q.component_mul(&q));
    }

    /// Corrects with a measurement z = (cx, cy, a, h) (H = [I 0]); a singular innovation
    /// covariance leaves the state as predicted.
    pub fn update(&mut self, z: [f64; 4]) {
        let h = self.mean[3].max(1.0);
        let r = Vector4::new(STD_POSITION * h, STD_POSITION * h, 1e-1, STD_POSITION * h);
        // S = H P Hᵀ + R: the top-left 4x4 block. It is symmetric positive definite, so it is
        // factored (Cholesky), as deep_sort does, instead of inverted.
        let s = self.cov.fixed_view::<4, 4>(0, 0) + nalgebra::Matrix4::from_diagonal(&r.component_mul(&r));
        let Some(chol) = s.cholesky() else { return };
        // K = P Hᵀ S⁻¹, i.e. Kᵀ = S⁻¹ (H P) with H P the top 4 rows of P.
        let hp = self.cov.fixed_view::<4, 8>(0, 0).into_owned();
        let k: M84 = chol.solve(&hp).transpose();
        let y = Vector4::from(z) - self.mean.fixed_rows::<4>(0);
        self.mean += k * y;
        // P ← P − K H P.
        self.cov -= k * hp;
    }

    /// The state as (cx, cy, a, h).
    pub fn measurement(&self) -> [f64; 4] {
        [self.mean[0], self.mean[1], self.mean[2], self.mean[3]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learns_constant_velocity() {
        let mut kf = KalmanBox::new([100.0, 50.0, 0.5, 40.0]);
        for t in 1..30 {
            kf.predict(1.0);
            kf.update([100.0 + 3.0 * t as f64, 50.0, 0.5, 40.0]);
        }
        assert!((kf.mean[4] - 3.0).abs() < 0.2, "vx {}", kf.mean[4]);
        kf.predict(1.0);
        assert!((kf.mean[0] - 190.0).abs() < 1.0, "cx {}", kf.mean[0]);
    }

    #[test]
    fn one_step_matches_the_textbook_equations() {
        // Independent reference: the same predict/update written as dense products with a
        // general (LU) inverse, against the blockwise/Cholesky form above.
        let mut kf = KalmanBox::new([320.0, 200.0, 0.6, 50.0]);
        kf.predict(1.0);
        kf.update([323.0, 201.0, 0.61, 51.0]);
        let (m0, p0) = (kf.mean, kf.cov);
        kf.predict(2.0);
        let mut f = M8::identity();
        for i in 0..4 {
            f[(i, i + 4)] = 2.0;
        }
        let h = m0[3].max(1.0);
        let q = stds(h, 1.0, 1.0);
        let (m1, p1) = (f * m0, f * p0 * f.transpose() + M8::from_diagonal(&q.component_mul(&q)));
        assert!((kf.mean - m1).norm() < 1e-9 && (kf.cov - p1).norm() < 1e-9);
        let z = Vector4::new(329.0, 203.0, 0.6, 52.0);
        kf.update([z[0], z[1], z[2], z[3]]);
        let hm = SMatrix::<f64, 4, 8>::identity();
        let hh = m1[3].max(1.0);
        let r = Vector4::new(STD_POSITION * hh, STD_POSITION * hh, 1e-1, STD_POSITION * hh);
        let s = hm * p1 * hm.transpose() + nalgebra::Matrix4::from_diagonal(&r.component_mul(&r));
        let k = p1 * hm.transpose() * s.try_inverse().unwrap();
        let m2 = m1 + k * (z - hm * m1);
        let p2 = (M8::identity() - k * hm) * p1;
        assert!((kf.mean - m2).norm() < 1e-9, "{} vs {}", kf.mean, m2);
        assert!((kf.cov - p2).norm() < 1e-9);
    }
}
