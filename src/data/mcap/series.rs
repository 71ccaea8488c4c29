//! Series detection: dwells grouped by their nominal tool points.

/// Group dwells into series by their nominal tool points: single-linkage clustering, two
/// points are linked when they are at most `threshold` metres apart. Returns the series index
/// of every point, series numbered in order of first appearance. A point with a non-finite
/// coordinate is linked to nothing and forms its own series.
pub fn cluster_series(points: &[[f64; 3]], threshold: f64) -> Vec<usize> {
    let n = points.len();
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let t2 = threshold * threshold;
    for i in 0..n {
        for j in (i + 1)..n {
            let d2: f64 = (0..3).map(|k| (points[i][k] - points[j][k]).powi(2)).sum();
            if d2 <= t2 {
                let (a, b) = (root(&mut parent, i), root(&mut parent, j));
                if a != b {
                    // The earlier point stays the root, so roots are first appearances.
                    parent[a.max(b)] = a.min(b);
                }
            }
        }
    }
    let mut label = vec![usize::MAX; n];
    let mut next = 0;
    (0..n)
        .map(|i| {
            let r = root(&mut parent, i);
            if label[r] == usize::MAX {
                label[r] = next;
                next += 1;
            }
            label[r]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cluster_series_links_within_threshold_in_order_of_appearance() {
        let p = [
            [1.0, 0.0, 0.0],
            [0.0, 0.0, 0.0],
            [1.005, 0.0, 0.0],
            [0.0, 0.009, 0.0],
            [0.0, 0.018, 0.0],
            [5.0, 5.0, 5.0],
        ];
        // Single linkage chains [1] - [3] - [4] (9 mm steps) at 1 cm.
        assert_eq!(cluster_series(&p, 0.01), vec![0, 1, 0, 1, 1, 2]);
        assert_eq!(cluster_series(&p, 0.001), vec![0, 1, 2, 3, 4, 5]);
        assert_eq!(cluster_series(&p, 100.0), vec![0; 6]);
        assert!(cluster_series(&[], 0.01).is_empty());
        assert_eq!(
            cluster_series(&[[f64::NAN, 0.0, 0.0], [0.0; 3], [0.0; 3]], 0.01),
            vec![0, 1, 1]
        );
    }
}
