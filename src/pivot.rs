//! Pivot calibration: the starting TCP of the seed paper, eqs. (12)-(16).
//!
//! Every pose of a series satisfies `X_f + R_f X_TCP = X_probe` (eq. 12), so each series is
//! the linear least-squares problem `[R_f  -I] [X_TCP; X_probe] = -X_f` (eq. 13-15); the
//! starting TCP is the mean of the per-series estimates (eq. 16).

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

/// Result of a pivot calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct Pivot {
    /// TCP in the flange frame (mean over series, eq. 16).
    pub tcp: Vector3<f64>,
    /// Per series: its own TCP estimate and fixed point, in the base frame.
    pub series: Vec<(Vector3<f64>, Vector3<f64>)>,
}

/// Solve eqs. (13)-(15) for one series of flange poses `(R_f, X_f)`.
pub fn pivot_series(
    poses: &[(Matrix3<f64>, Vector3<f64>)],
) -> Result<(Vector3<f64>, Vector3<f64>), String> {
    let m = poses.len();
    if m < 2 {
        return Err(format!("pivot calibration needs at least 2 poses, got {m}"));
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
        return Err(
            "the tool orientations do not vary enough: the TCP (pivot) is unidentifiable".into(),
        );
    }
    let sol = svd.solve(&b, 0.0)?;
    Ok((
        Vector3::new(sol[0], sol[1], sol[2]),
        Vector3::new(sol[3], sol[4], sol[5]),
    ))
}

/// Poses above which [`pivot_calibration`] solves the series in parallel.
const PARALLEL_POSES: usize = 2000;

/// Eq. (16): pivot-calibrate every series and average the TCP estimates.
pub fn pivot_calibration(series: &[Vec<(Matrix3<f64>, Vector3<f64>)>]) -> Result<Pivot, String> {
    if series.is_empty() {
        return Err("pivot calibration needs at least one probe-point series".into());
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
    let mut out = Vec::with_capacity(series.len());
    for (i, r) in solved.into_iter().enumerate() {
        out.push(r.map_err(|e| format!("series {i}: {e}"))?);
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
            let err = pool.install(|| pivot_calibration(&bad)).unwrap_err();
            assert!(err.starts_with("series 17: "), "{err}");
        }
    }

    #[test]
    fn constant_orientation_is_refused() {
        let r = Matrix3::identity();
        let poses = vec![
            (r, Vector3::new(0.1, 0.0, 0.0)),
            (r, Vector3::new(0.1, 0.0, 0.0)),
            (r, Vector3::new(0.1, 0.0, 0.0)),
        ];
        assert!(pivot_series(&poses).unwrap_err().contains("unidentifiable"));
    }
}
