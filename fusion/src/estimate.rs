//! Measurement-level estimation (the paper's Eq. 1–5 and the classic estimators beside it).
//!
//! Weighted least squares / BLUE for one sensor and in batch (information) form over n
//! sensors, covariance intersection for sources whose cross-correlation is unknown, and a
//! linear Kalman filter with a constant-velocity constructor and the Joseph-form update.
//! Every inversion is checked: a singular, ill-conditioned or non-positive-definite system is
//! an [`EstimateError`], never a silent NaN.

/// The matrix and vector types of this module's API (nalgebra's, re-exported so that callers
/// use the same version).
pub use nalgebra::{DMatrix, DVector};

/// Smallest accepted reciprocal condition number (λmin/λmax) of a matrix we invert.
pub const MIN_RCOND: f64 = 1e-12;

/// Why an estimate could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum EstimateError {
    /// Two operands do not have compatible shapes.
    #[error("dimension mismatch in {what}: expected {expected}, found {found}")]
    Dimension {
        /// Which operand is wrong.
        what: &'static str,
        /// Shape that was expected.
        expected: String,
        /// Shape that was given.
        found: String,
    },
    /// A matrix to invert is singular or too badly conditioned to trust.
    #[error(
        "{what} is singular or ill-conditioned (reciprocal condition {rcond:.3e} < {min:.0e})"
    )]
    IllConditioned {
        /// Which matrix.
        what: &'static str,
        /// Its reciprocal condition number λmin/λmax.
        rcond: f64,
        /// The threshold it failed.
        min: f64,
    },
    /// A covariance is not symmetric positive definite.
    #[error("{what} is not symmetric positive definite")]
    NotPositiveDefinite {
        /// Which matrix.
        what: &'static str,
    },
    /// An input holds NaN or infinity.
    #[error("{what} holds a non-finite value")]
    NonFinite {
        /// Which input.
        what: &'static str,
    },
    /// No measurement was given.
    #[error("no measurements to fuse")]
    Empty,
}

/// A Gaussian estimate: mean and covariance.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Estimated state ŷ.
    pub mean: DVector<f64>,
    /// Its covariance Cov(ŷ).
    pub cov: DMatrix<f64>,
}

/// One sensor's linear measurement x = Z y + e with E(eeᵀ) = R.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    /// Measurement matrix Z (n_x × n_y).
    pub z: DMatrix<f64>,
    /// Noise covariance R (n_x × n_x), symmetric positive definite.
    pub r: DMatrix<f64>,
    /// Measured values x (n_x).
    pub x: DVector<f64>,
}

fn finite_m(m: &DMatrix<f64>, what: &'static str) -> Result<(), EstimateError> {
    if m.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(EstimateError::NonFinite { what })
    }
}

fn finite_v(v: &DVector<f64>, what: &'static str) -> Result<(), EstimateError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(EstimateError::NonFinite { what })
    }
}

fn shape(m: &DMatrix<f64>) -> String {
    format!("{}×{}", m.nrows(), m.ncols())
}

fn dim_err(what: &'static str, expected: String, found: String) -> EstimateError {
    EstimateError::Dimension {
        what,
        expected,
        found,
    }
}

/// Inverts a symmetric positive-definite matrix, refusing singular or ill-conditioned ones.
///
/// The matrix is symmetrised first (`(A + Aᵀ)/2`) to absorb rounding; asymmetry beyond
/// rounding (relative 1e-9) is rejected.
pub fn spd_inverse(a: &DMatrix<f64>, what: &'static str) -> Result<DMatrix<f64>, EstimateError> {
    if !a.is_square() {
        return Err(dim_err(what, "a square matrix".into(), shape(a)));
    }
    finite_m(a, what)?;
    let n = a.nrows();
    if n == 0 {
        return Err(dim_err(what, "a non-empty matrix".into(), shape(a)));
    }
    let scale = a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let asym = (a - a.transpose())
        .iter()
        .fold(0.0f64, |m, v| m.max(v.abs()));
    if asym > 1e-9 * scale.max(f64::MIN_POSITIVE) {
        return Err(EstimateError::NotPositiveDefinite { what });
    }
    let sym = (a + a.transpose()) * 0.5;
    let eig = sym.clone().symmetric_eigen();
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for &l in eig.eigenvalues.iter() {
        lo = lo.min(l);
        hi = hi.max(l.abs());
    }
    if lo <= 0.0 && hi > 0.0 && lo < -MIN_RCOND * hi {
        return Err(EstimateError::NotPositiveDefinite { what });
    }
    let rcond = if hi > 0.0 { lo.max(0.0) / hi } else { 0.0 };
    if rcond < MIN_RCOND {
        return Err(EstimateError::IllConditioned {
            what,
            rcond,
            min: MIN_RCOND,
        });
    }
    let chol = sym
        .cholesky()
        .ok_or(EstimateError::NotPositiveDefinite { what })?;
    let inv = chol.inverse();
    finite_m(&inv, what)?;
    Ok(inv)
}

/// Weighted least squares / BLUE (Eq. 4): ŷ = (ZᵀR⁻¹Z)⁻¹ZᵀR⁻¹x, Cov(ŷ) = (ZᵀR⁻¹Z)⁻¹.
///
/// ```
/// use nalgebra::{dmatrix, dvector};
/// use roadctx_fusion::estimate::wls;
/// let z = dmatrix![1.0, 0.0; 0.0, 1.0; 1.0, 1.0];
/// let r = nalgebra::DMatrix::from_diagonal(&dvector![0.5, 1.0, 2.0]);
/// let e = wls(&z, &r, &dvector![1.1, 1.9, 3.2]).unwrap();
/// assert!((e.mean[0] - 79.0 / 70.0).abs() < 1e-12);
/// ```
pub fn wls(
    z: &DMatrix<f64>,
    r: &DMatrix<f64>,
    x: &DVector<f64>,
) -> Result<Estimate, EstimateError> {
    wls_batch(&[Measurement {
        z: z.clone(),
        r: r.clone(),
        x: x.clone(),
    }])
}

/// Ordinary least squares (Eq. 3): ŷ = (ZᵀZ)⁻¹Zᵀx, i.e. WLS with R = I.
pub fn ols(z: &DMatrix<f64>, x: &DVector<f64>) -> Result<DVector<f64>, EstimateError> {
    let r = DMatrix::identity(z.nrows(), z.nrows());
    Ok(wls(z, &r, x)?.mean)
}

/// Batch BLUE over n sensors (Eq. 5 in information form): ŷ = [Σ ZᵢᵀRᵢ⁻¹Zᵢ]⁻¹ Σ ZᵢᵀRᵢ⁻¹xᵢ.
///
/// The paper prints Rᵢ where Rᵢ⁻¹ is meant (the weights are the inverse noise covariances);
/// this function uses Rᵢ⁻¹. Every sensor must observe the same state dimension n_y.
pub fn wls_batch(measurements: &[Measurement]) -> Result<Estimate, EstimateError> {
    let first = measurements.first().ok_or(EstimateError::Empty)?;
    let ny = first.z.ncols();
    let mut info = DMatrix::<f64>::zeros(ny, ny);
    let mut vec = DVector::<f64>::zeros(ny);
    for m in measurements {
        if m.z.ncols() != ny {
            return Err(dim_err(
                "measurement matrix Z",
                format!("{ny} columns"),
                shape(&m.z),
            ));
        }
        let nx = m.z.nrows();
        if m.r.nrows() != nx || m.r.ncols() != nx {
            return Err(dim_err(
                "noise covariance R",
                format!("{nx}×{nx}"),
                shape(&m.r),
            ));
        }
        if m.x.len() != nx {
            return Err(dim_err(
                "measurement x",
                format!("{nx} values"),
                m.x.len().to_string(),
            ));
        }
        finite_m(&m.z, "measurement matrix Z")?;
        finite_v(&m.x, "measurement x")?;
        let ri = spd_inverse(&m.r, "noise covariance R")?;
        let zt_ri = m.z.transpose() * ri;
        info += &zt_ri * &m.z;
        vec += &zt_ri * &m.x;
    }
    let cov = spd_inverse(&info, "information matrix ZᵀR⁻¹Z")?;
    let mean = &cov * vec;
    finite_v(&mean, "estimate")?;
    Ok(Estimate { mean, cov })
}

/// How covariance intersection chooses its weight ω.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum CiCriterion {
    /// ω minimises trace(P).
    Trace,
    /// ω minimises det(P).
    Determinant,
    /// Closed form ω = tr(Pb)/(tr(Pa)+tr(Pb)) (Niehsen's fast CI).
    Fast,
}

/// Result of covariance intersection.
#[derive(Debug, Clone, PartialEq)]
pub struct CiResult {
    /// Fused estimate.
    pub estimate: Estimate,
    /// Weight ω given to source a (1 − ω to b).
    pub omega: f64,
}

/// Covariance intersection (Julier & Uhlmann 1997) of two estimates with unknown correlation:
/// P⁻¹ = ωPa⁻¹ + (1−ω)Pb⁻¹, x = P(ωPa⁻¹a + (1−ω)Pb⁻¹b), ω ∈ [0, 1].
///
/// The optimising criteria are convex in ω; their minimum is where the derivative changes
/// sign (trace: −tr(P D P), determinant: −tr(P D), D = Pa⁻¹ − Pb⁻¹), found by bisection to
/// the last bit of ω, or a bound of [0, 1] when the derivative keeps one sign. (A search on
/// the objective itself cannot resolve ω better than about 1e-8: the objective is flat
/// there to the last bit.)
pub fn covariance_intersection(
    a: &Estimate,
    b: &Estimate,
    criterion: CiCriterion,
) -> Result<CiResult, EstimateError> {
    let n = a.mean.len();
    if a.cov.nrows() != n || a.cov.ncols() != n {
        return Err(dim_err("covariance Pa", format!("{n}×{n}"), shape(&a.cov)));
    }
    if b.mean.len() != n {
        return Err(dim_err(
            "estimate b",
            format!("{n} values"),
            b.mean.len().to_string(),
        ));
    }
    if b.cov.nrows() != n || b.cov.ncols() != n {
        return Err(dim_err("covariance Pb", format!("{n}×{n}"), shape(&b.cov)));
    }
    finite_v(&a.mean, "estimate a")?;
    finite_v(&b.mean, "estimate b")?;
    let ia = spd_inverse(&a.cov, "covariance Pa")?;
    let ib = spd_inverse(&b.cov, "covariance Pb")?;
    let fuse = |w: f64| -> Result<DMatrix<f64>, EstimateError> {
        spd_inverse(&(&ia * w + &ib * (1.0 - w)), "fused information")
    };
    let omega = match criterion {
        CiCriterion::Fast => {
            let (ta, tb) = (a.cov.trace(), b.cov.trace());
            tb / (ta + tb)
        }
        CiCriterion::Trace | CiCriterion::Determinant => {
            let d = &ia - &ib;
            let trace = criterion == CiCriterion::Trace;
            root_of_increasing(|w| {
                let p = fuse(w)?;
                Ok(if trace {
                    -(&p * &d * &p).trace()
                } else {
                    -(&p * &d).trace()
                })
            })?
        }
    };
    let cov = fuse(omega)?;
    let mean = &cov * (&ia * &a.mean * omega + &ib * &b.mean * (1.0 - omega));
    Ok(CiResult {
        estimate: Estimate { mean, cov },
        omega,
    })
}

/// Where a non-decreasing function on [0, 1] changes sign (the minimum of a convex function
/// given its derivative): 0 when it is ≥ 0 there, 1 when it is ≤ 0 at 1, else bisection until
/// the interval is one ulp wide.
fn root_of_increasing<F>(g: F) -> Result<f64, EstimateError>
where
    F: Fn(f64) -> Result<f64, EstimateError>,
{
    if g(0.0)? >= 0.0 {
        return Ok(0.0);
    }
    if g(1.0)? <= 0.0 {
        return Ok(1.0);
    }
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        let v = g(mid)?;
        if v == 0.0 {
            return Ok(mid);
        }
        if v < 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(0.5 * (lo + hi))
}

/// A linear Kalman filter x' = Fx + w, z = Hx + v (FilterPy's conventions).
#[derive(Debug, Clone, PartialEq)]
pub struct KalmanFilter {
    /// State estimate x.
    pub x: DVector<f64>,
    /// State covariance P.
    pub p: DMatrix<f64>,
    /// State transition F.
    pub f: DMatrix<f64>,
    /// Process noise Q.
    pub q: DMatrix<f64>,
    /// Measurement matrix H.
    pub h: DMatrix<f64>,
    /// Measurement noise R.
    pub r: DMatrix<f64>,
}

impl KalmanFilter {
    /// A filter from its matrices, checking their shapes against the state (n = `x0.len()`)
    /// and measurement (m = `h.nrows()`) sizes: F, Q, P0 n×n, H m×n, R m×m, all finite.
    pub fn new(
        x0: DVector<f64>,
        p0: DMatrix<f64>,
        f: DMatrix<f64>,
        q: DMatrix<f64>,
        h: DMatrix<f64>,
        r: DMatrix<f64>,
    ) -> Result<Self, EstimateError> {
        let n = x0.len();
        if n == 0 {
            return Err(dim_err("state x0", "at least 1 value".into(), "0".into()));
        }
        let m = h.nrows();
        let square = |a: &DMatrix<f64>, k: usize, what: &'static str| {
            if a.nrows() == k && a.ncols() == k {
                Ok(())
            } else {
                Err(dim_err(what, format!("{k}×{k}"), shape(a)))
            }
        };
        square(&p0, n, "state covariance P0")?;
        square(&f, n, "state transition F")?;
        square(&q, n, "process noise Q")?;
        if m == 0 || h.ncols() != n {
            return Err(dim_err(
                "measurement matrix H",
                format!("m×{n} with m ≥ 1"),
                shape(&h),
            ));
        }
        square(&r, m, "measurement noise R")?;
        finite_v(&x0, "state x0")?;
        for (a, what) in [
            (&p0, "state covariance P0"),
            (&f, "state transition F"),
            (&q, "process noise Q"),
            (&h, "measurement matrix H"),
            (&r, "measurement noise R"),
        ] {
            finite_m(a, what)?;
        }
        Ok(Self {
            x: x0,
            p: p0,
            f,
            q,
            h,
            r,
        })
    }

    /// A constant-velocity filter in `dim` spatial dimensions with time step `dt_s`.
    ///
    /// State order is `[p_1..p_dim, v_1..v_dim]`, starting at zero with P = `p0`·I; only
    /// positions are measured (R = `r`·I). Q is the discrete white-noise-acceleration model
    /// `q`·[[dt⁴/4, dt³/2], [dt³/2, dt²]] per axis.
    pub fn constant_velocity(dim: usize, dt_s: f64, q: f64, r: f64, p0: f64) -> Self {
        let n = 2 * dim;
        let mut f = DMatrix::identity(n, n);
        let mut qm = DMatrix::zeros(n, n);
        let q1 = [
            [dt_s.powi(4) / 4.0, dt_s.powi(3) / 2.0],
            [dt_s.powi(3) / 2.0, dt_s * dt_s],
        ];
        for k in 0..dim {
            let idx = [k, dim + k];
            f[(k, dim + k)] = dt_s;
            for i in 0..2 {
                for j in 0..2 {
                    qm[(idx[i], idx[j])] = q1[i][j] * q;
                }
            }
        }
        let mut h = DMatrix::zeros(dim, n);
        for k in 0..dim {
            h[(k, k)] = 1.0;
        }
        Self {
            x: DVector::zeros(n),
            p: DMatrix::identity(n, n) * p0,
            f,
            q: qm,
            h,
            r: DMatrix::identity(dim, dim) * r,
        }
    }

    /// Prediction: x = Fx, P = FPFᵀ + Q.
    pub fn predict(&mut self) {
        self.x = &self.f * &self.x;
        self.p = &self.f * &self.p * self.f.transpose() + &self.q;
    }

    /// Update with measurement `z`, Joseph form P = (I−KH)P(I−KH)ᵀ + KRKᵀ.
    ///
    /// Returns the innovation y = z − Hx. A singular innovation covariance S is an error
    /// and leaves the filter unchanged.
    pub fn update(&mut self, z: &DVector<f64>) -> Result<DVector<f64>, EstimateError> {
        if z.len() != self.h.nrows() {
            return Err(dim_err(
                "measurement z",
                format!("{} values", self.h.nrows()),
                z.len().to_string(),
            ));
        }
        finite_v(z, "measurement z")?;
        let y = z - &self.h * &self.x;
        let pht = &self.p * self.h.transpose();
        let s = &self.h * &pht + &self.r;
        let si = spd_inverse(&s, "innovation covariance S")?;
        let k = pht * si;
        let n = self.x.len();
        let ikh = DMatrix::identity(n, n) - &k * &self.h;
        let x = &self.x + &k * &y;
        let p = &ikh * &self.p * ikh.transpose() + &k * &self.r * k.transpose();
        finite_v(&x, "state x")?;
        finite_m(&p, "state covariance P")?;
        self.x = x;
        self.p = p;
        Ok(y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{dmatrix, dvector};

    #[test]
    fn singular_information_is_an_error() {
        // two identical rows observe only y1 + y2: y is not identifiable
        let z = dmatrix![1.0, 1.0; 1.0, 1.0];
        let r = DMatrix::identity(2, 2);
        let e = wls(&z, &r, &dvector![1.0, 2.0]).unwrap_err();
        assert!(matches!(e, EstimateError::IllConditioned { .. }), "{e}");
    }

    #[test]
    fn nearly_singular_is_an_error() {
        let z = dmatrix![1.0, 1.0; 1.0, 1.0 + 1e-9];
        let r = DMatrix::identity(2, 2);
        assert!(wls(&z, &r, &dvector![1.0, 2.0]).is_err());
    }

    #[test]
    fn bad_shapes_and_values_are_errors() {
        let z = dmatrix![1.0, 0.0; 0.0, 1.0];
        let r = DMatrix::identity(3, 3);
        assert!(matches!(
            wls(&z, &r, &dvector![1.0, 2.0]),
            Err(EstimateError::Dimension { .. })
        ));
        let r = DMatrix::identity(2, 2);
        assert!(matches!(
            wls(&z, &r, &dvector![f64::NAN, 2.0]),
            Err(EstimateError::NonFinite { .. })
        ));
        let neg = dmatrix![1.0, 0.0; 0.0, -1.0];
        assert!(matches!(
            wls(&z, &neg, &dvector![1.0, 2.0]),
            Err(EstimateError::NotPositiveDefinite { .. })
        ));
        assert_eq!(wls_batch(&[]), Err(EstimateError::Empty));
    }

    #[test]
    fn ols_recovers_a_line() {
        let z = dmatrix![1.0, 0.0; 1.0, 1.0; 1.0, 2.0; 1.0, 3.0];
        let y = ols(&z, &dvector![1.0, 3.0, 5.0, 7.0]).unwrap();
        assert!((y[0] - 1.0).abs() < 1e-12 && (y[1] - 2.0).abs() < 1e-12);
    }

    #[test]
    fn kalman_rejects_wrong_measurement_size() {
        let mut kf = KalmanFilter::constant_velocity(2, 1.0, 0.1, 1.0, 1.0);
        assert!(kf.update(&dvector![1.0]).is_err());
        assert!(kf.update(&dvector![1.0, f64::INFINITY]).is_err());
        assert_eq!(kf.x, DVector::zeros(4));
    }
}
