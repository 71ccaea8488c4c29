//! Pivot calibration: the starting TCP of the seed paper, eqs. (12)-(16).
//!
//! Every pose of a series satisfies `X_f + R_f X_TCP = X_probe` (eq. 12), so each series is
//! the linear least-squares problem `[R_f  -I] [X_TCP; X_probe] = -X_f` (eq. 13-15); the
//! starting TCP is the mean of the per-series estimates (eq. 16).

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

/// One series' pivot estimate: its TCP in the flange frame and its fixed point in the base frame.
pub type SeriesPivot = (Vector3<f64>, Vector3<f64>);

/// Result of a pivot calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct Pivot {
    /// TCP in the flange frame (mean over series, eq. 16).
    pub tcp: Vector3<f64>,
    /// Per series: its own TCP estimate and fixed point, in the base frame.
    pub series: Vec<SeriesPivot>,
}

/// Why a pivot calibration has no answer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PivotError {
    /// A series of fewer than 2 poses.
    #[error("pivot calibration needs at least 2 poses, got {0}")]
    TooFewPoses(usize),
    /// The orientations of a series are (nearly) the same: eq. (15) is singular.
    #[error("the tool orientations do not vary enough: the TCP (pivot) is unidentifiable")]
    Unidentifiable,
    /// The least-squares solve failed.
    #[error("{0}")]
    Solve(&'static str),
    /// No series at all.
    #[error("pivot calibration needs at least one probe-point series")]
    NoSeries,
    /// The first failing series (its index in order).
    #[error("series {series}: {error}")]
    Series {
        /// Index of the series.
        series: usize,
        /// Why it fails.
        error: Box<PivotError>,
    },
}

/// Solve eqs. (13)-(15) for one series of flange poses `(R_f, X_f)`.
pub fn pivot_series(poses: &[(Matrix3<f64>, Vector3<f64>)]) -> Result<SeriesPivot, PivotError> {
    let m = poses.len();
    if m < 2 {
        return Err(PivotError::TooFewPoses(m));
    }
    let mut a = DMatrix::zeros(3 * m, 6);
    let mut b = DVector::zeros(3 * m);
    for (i, (r, x)) in poses.iter().enumerate() {
        for row in 0..3 {
            for col in 0..3 {
                a[(3 * i + row, col)] = r[(row, col)];
            }
            a[(3 * i + row, 3 + row)] = -1.0;
            b[3 * i + row] = -x[row];
        }
    }
    let svd = a.svd(true, true);
    let smax = svd.singular_values.max();
    let smin = svd.singular_values.min();
    if smin <= 1e-9 * smax {
        return Err(PivotError::Unidentifiable);
    }
    let sol = svd.solve(&b, 0.0).map_err(PivotError::Solve)?;
    Ok((
        Vector3::new(sol[0], sol[1], sol[2]),
        Vector3::new(sol[3], sol[4], sol[5]),
    ))
}

/// Poses above which [`pivot_calibration`] solves the series in parallel.
const PARALLEL_POSES: usize = 2000;

/// Eq. (16): pivot-calibrate every series and average the TCP estimates.
pub fn pivot_calibration(
    series: &[Vec<(Matrix3<f64>, Vector3<f64>)>],
) -> Result<Pivot, PivotError> {
    if series.is_empty() {
        return Err(PivotError::NoSeries);
    }
    // Series are independent: solved in parallel above PARALLEL_POSES poses (rayon), in
    // order, so the estimates have the same bits for any thread count; the first failing
    // series (in order) is the one reported.
    let poses: usize = series.iter().map(Vec::len).sum();
    let solved: Vec<_> = if poses > PARALLEL_POSES {
        use rayon::prelude::*;
        series.par_iter().map(|s| pivot_series(s)).collect()
    } else {
        series.iter().map(|s| pivot_series(s)).collect()
    };
    pivot_combine(solved)
}

/// Eq. (16) from the per-series results of [`pivot_series`] (in series order): the mean TCP,
/// or the first series' error. With [`pivot_series`] of each series this is
/// [`pivot_calibration`], without holding the flange poses of every series at once.
pub fn pivot_combine(estimates: Vec<Result<SeriesPivot, PivotError>>) -> Result<Pivot, PivotError> {
    if estimates.is_empty() {
        return Err(PivotError::NoSeries);
    }
    let mut out = Vec::with_capacity(estimates.len());
    for (i, s) in estimates.into_iter().enumerate() {
        out.push(s.map_err(|e| PivotError::Series {
            series: i,
            error: Box::new(e),
        })?);
    }
    let tcp = out.iter().map(|(t, _)| t).sum::<Vector3<f64>>() / out.len() as f64;
    Ok(Pivot { tcp, series: out })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    #[test]
    fn pivot_recovers_a_known_tip() {
        let tcp = Vector3::new(0.01, -0.02, 0.15);
        let point = Vector3::new(0.5, 0.1, 0.3);
        let poses: Vec<_> = (0..8)
            .map(|k| {
                let r = Rotation3::from_euler_angles(
                    0.3 * k as f64,
                    -0.2 * k as f64,
                    0.5 + 0.1 * k as f64,
                )
                .into_inner();
                (r, point - r * tcp)
            })
            .collect();
        let (t, p) = pivot_series(&poses).unwrap();
        assert!((t - tcp).norm() < 1e-12 && (p - point).norm() < 1e-12);
    }

    /// Above `PARALLEL_POSES` the series are solved in parallel: every estimate has the bits
    /// of its own serial solve for any thread count, and the first failing series in order is
    /// the one named.
    #[test]
    fn parallel_series_equal_the_serial_solves_and_name_the_first_failure() {
        let series: Vec<Vec<(Matrix3<f64>, Vector3<f64>)>> = (0..40)
            .map(|s| {
                let tcp = Vector3::new(0.01, -0.02, 0.15 + 1e-3 * s as f64);
                let point = Vector3::new(0.5, 0.1 * s as f64, 0.3);
                (0..60)
                    .map(|k| {
                        let t = (k + s) as f64;
                        let r = Rotation3::from_euler_angles(0.3 * t, -0.2 * t, 0.5 + 0.1 * t)
                            .into_inner();
                        (r, point - r * tcp)
                    })
                    .collect()
            })
            .collect();
        assert!(series.iter().map(Vec::len).sum::<usize>() > PARALLEL_POSES);
        let serial: Vec<_> = series.iter().map(|s| pivot_series(s).unwrap()).collect();
        let mean = serial.iter().map(|(t, _)| t).sum::<Vector3<f64>>() / serial.len() as f64;
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let p = pool.install(|| pivot_calibration(&series)).unwrap();
            assert_eq!(p.series, serial, "{threads} threads");
            assert_eq!(p.tcp, mean, "{threads} threads");
            assert!((p.tcp - Vector3::new(0.01, -0.02, 0.1695)).norm() < 1e-12);
        }
        // constant orientation in series 30 and 17: series 17 is named
        let mut bad = series.clone();
        for s in [30, 17] {
            for pose in &mut bad[s] {
                pose.0 = Matrix3::identity();
            }
        }
        for threads in [1, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let err = pool
                .install(|| pivot_calibration(&bad))
                .unwrap_err()
                .to_string();
            assert!(err.starts_with("series 17: "), "{err}");
        }
    }

    /// Per-series estimates combined ([`pivot_combine`], what the run does series by series)
    /// are the estimates of [`pivot_calibration`] of all series: mean TCP, the first failing
    /// series named.
    #[test]
    fn combined_series_estimates_are_the_calibration_of_all_series() {
        let tcp = Vector3::new(0.01, -0.02, 0.15);
        let series: Vec<Vec<_>> = (0..3)
            .map(|s| {
                let point = Vector3::new(0.5, 0.1 * s as f64, 0.3);
                (0..6)
                    .map(|k| {
                        let r = Rotation3::from_euler_angles(
                            0.3 * k as f64 + 0.1 * s as f64,
                            -0.2 * k as f64,
                            0.5 + 0.1 * k as f64,
                        )
                        .into_inner();
                        // a different small tip error per series, so the mean is not trivial
                        (
                            r,
                            point - r * (tcp + Vector3::new(1e-4 * s as f64, 0.0, 0.0)),
                        )
                    })
                    .collect()
            })
            .collect();
        let all = pivot_calibration(&series).unwrap();
        let each = pivot_combine(series.iter().map(|s| pivot_series(s)).collect()).unwrap();
        assert_eq!(all, each);
        let mean = (0..3).map(|s| tcp.x + 1e-4 * s as f64).sum::<f64>() / 3.0;
        assert!((all.tcp.x - mean).abs() < 1e-12 && (all.tcp.z - tcp.z).abs() < 1e-12);
        let mut bad = series.clone();
        bad[1].truncate(1);
        let e = pivot_combine(bad.iter().map(|s| pivot_series(s)).collect())
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("series 1: "), "{e}");
        assert!(pivot_combine(Vec::new()).is_err());
    }

    #[test]
    fn constant_orientation_is_refused() {
        let r = Matrix3::identity();
        let poses = vec![
            (r, Vector3::new(0.1, 0.0, 0.0)),
            (r, Vector3::new(0.1, 0.0, 0.0)),
            (r, Vector3::new(0.1, 0.0, 0.0)),
        ];
        let e = pivot_series(&poses).unwrap_err();
        assert_eq!(e, PivotError::Unidentifiable);
        assert!(e.to_string().contains("unidentifiable"));
    }
}
