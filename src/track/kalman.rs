//! Constant-velocity Kalman filter on (cx, cy, aspect, height), as in SORT/ByteTrack
//! (Wojke et al. 2017, deep_sort/kalman_filter.py): state x = (cx, cy, a, h, vcx, vcy, va, vh),
//! process and measurement noise scaled by the box height.

type V8 = [f64; 8];
type M8 = [[f64; 8]; 8];
type V4 = [f64; 4];
type M4 = [[f64; 4]; 4];

const STD_POSITION: f64 = 1.0 / 20.0;
const STD_VELOCITY: f64 = 1.0 / 160.0;

#[derive(Debug, Clone, PartialEq)]
pub struct KalmanBox {
    pub mean: V8,
    pub cov: M8,
}

impl KalmanBox {
    /// Starts a track from a measurement (cx, cy, a, h) with zero velocity.
    pub fn new(z: V4) -> Self {
        let h = z[3].max(1.0);
        let std = [
            2.0 * STD_POSITION * h,
            2.0 * STD_POSITION * h,
            1e-2,
            2.0 * STD_POSITION * h,
            10.0 * STD_VELOCITY * h,
            10.0 * STD_VELOCITY * h,
            1e-5,
            10.0 * STD_VELOCITY * h,
        ];
        let mut cov = [[0.0; 8]; 8];
        for i in 0..8 {
            cov[i][i] = std[i] * std[i];
        }
        Self { mean: [z[0], z[1], z[2], z[3], 0.0, 0.0, 0.0, 0.0], cov }
    }

    /// Predicts one step of `dt` frames ahead (x ← Fx, P ← FPFᵀ + Q).
    pub fn predict(&mut self, dt: f64) {
        let h = self.mean[3].max(1.0);
        for i in 0..4 {
            self.mean[i] += dt * self.mean[i + 4];
        }
        // FPFᵀ with F = [[I, dt I], [0, I]], done blockwise without allocating.
        let p = self.cov;
        let mut n = [[0.0; 8]; 8];
        for i in 0..8 {
            for j in 0..8 {
                let mut v = p[i][j];
                if i < 4 {
                    v += dt * p[i + 4][j];
                }
                if j < 4 {
                    v += dt * p[i][j + 4];
                }
                if i < 4 && j < 4 {
                    v += dt * dt * p[i + 4][j + 4];
                }
                n[i][j] = v;
            }
        }
        let q = [STD_POSITION * h, STD_POSITION * h, 1e-2, STD_POSITION * h, STD_VELOCITY * h, STD_VELOCITY * h, 1e-5, STD_VELOCITY * h];
        for i in 0..8 {
            n[i][i] += q[i] * q[i];
        }
        self.cov = n;
    }

    /// Corrects with a measurement z = (cx, cy, a, h) (H = [I 0]).
    pub fn update(&mut self, z: V4) {
        let h = self.mean[3].max(1.0);
        let r = [STD_POSITION * h, STD_POSITION * h, 1e-1, STD_POSITION * h];
        // S = H P Hᵀ + R: the top-left 4x4 block.
        let mut s: M4 = [[0.0; 4]; 4];
        for i in 0..4 {
            for j in 0..4 {
                s[i][j] = self.cov[i][j];
            }
            s[i][i] += r[i] * r[i];
        }
        let Some(s_inv) = invert4(&s) else { return };
        // K = P Hᵀ S⁻¹: 8x4.
        let mut k = [[0.0; 4]; 8];
        for i in 0..8 {
            for j in 0..4 {
                k[i][j] = (0..4).map(|m| self.cov[i][m] * s_inv[m][j]).sum();
            }
        }
        let y: V4 = [z[0] - self.mean[0], z[1] - self.mean[1], z[2] - self.mean[2], z[3] - self.mean[3]];
        for i in 0..8 {
            self.mean[i] += (0..4).map(|j| k[i][j] * y[j]).sum::<f64>();
        }
        // P ← P − K H P (H P is the top 4 rows of P).
        let p = self.cov;
        for i in 0..8 {
            for j in 0..8 {
                self.cov[i][j] = p[i][j] - (0..4).map(|m| k[i][m] * p[m][j]).sum::<f64>();
            }
        }
    }

    /// The state as (cx, cy, a, h).
    pub fn measurement(&self) -> V4 {
        [self.mean[0], self.mean[1], self.mean[2], self.mean[3]]
    }
}

/// Gauss-Jordan inverse with partial pivoting; `None` if singular.
fn invert4(m: &M4) -> Option<M4> {
    let mut a = *m;
    let mut inv: M4 = [[0.0; 4]; 4];
    for (i, row) in inv.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for col in 0..4 {
        let pivot = (col..4).max_by(|&x, &y| a[x][col].abs().total_cmp(&a[y][col].abs()))?;
        if a[pivot][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, pivot);
        inv.swap(col, pivot);
        let d = a[col][col];
        for j in 0..4 {
            a[col][j] /= d;
            inv[col][j] /= d;
        }
        for r in 0..4 {
            if r != col {
                let f = a[r][col];
                for j in 0..4 {
                    a[r][j] -= f * a[col][j];
                    inv[r][j] -= f * inv[col][j];
                }
            }
        }
    }
    Some(inv)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_of_known_matrix() {
        let m = [[4.0, 7.0, 2.0, 0.0], [3.0, 6.0, 1.0, 0.0], [2.0, 5.0, 3.0, 0.0], [0.0, 0.0, 0.0, 2.0]];
        let inv = invert4(&m).unwrap();
        for i in 0..4 {
            for j in 0..4 {
                let v: f64 = (0..4).map(|k| m[i][k] * inv[k][j]).sum();
                assert!((v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-9);
            }
        }
        assert!(invert4(&[[0.0; 4]; 4]).is_none());
    }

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
}
