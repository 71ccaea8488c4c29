//! [`JointRows`]: the joint vectors of a data set in one flat row-major buffer.

/// Joint vectors of many rows, `dof` values per row, stored row-major in one buffer (no
/// allocation per row: 8 bytes per value, nothing else per row).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JointRows {
    dof: usize,
    rows: usize,
    data: Vec<f64>,
}

impl JointRows {
    /// No rows of `dof` values.
    pub fn new(dof: usize) -> JointRows {
        JointRows {
            dof,
            rows: 0,
            data: Vec::new(),
        }
    }

    /// No rows of `dof` values, with room for `rows` rows.
    pub fn with_capacity(dof: usize, rows: usize) -> JointRows {
        JointRows {
            dof,
            rows: 0,
            data: Vec::with_capacity(dof.saturating_mul(rows)),
        }
    }

    /// Rows of `dof` values from a flat row-major buffer, or `None` if its length is not a
    /// multiple of `dof` (with `dof = 0`, only an empty buffer gives no rows).
    pub fn from_flat(dof: usize, data: Vec<f64>) -> Option<JointRows> {
        if dof == 0 {
            return data.is_empty().then(|| JointRows::new(0));
        }
        data.len().is_multiple_of(dof).then(|| JointRows {
            dof,
            rows: data.len() / dof,
            data,
        })
    }

    /// Rows from per-row vectors, or `None` if they do not all have `dof` values.
    pub fn from_rows<'a, I>(dof: usize, rows: I) -> Option<JointRows>
    where
        I: IntoIterator<Item = &'a [f64]>,
    {
        let mut out = JointRows::new(dof);
        for r in rows {
            if r.len() != dof {
                return None;
            }
            out.data.extend_from_slice(r);
            out.rows += 1;
        }
        Some(out)
    }

    /// Rows from owned per-row vectors (`dof` from the first row; `None` if they differ).
    pub fn from_vecs(rows: &[Vec<f64>]) -> Option<JointRows> {
        let dof = rows.first().map_or(0, Vec::len);
        JointRows::from_rows(dof, rows.iter().map(Vec::as_slice))
    }

    /// Values per row.
    pub fn dof(&self) -> usize {
        self.dof
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.rows
    }

    /// True without rows.
    pub fn is_empty(&self) -> bool {
        self.rows == 0
    }

    /// Row `i` (panics past the end, like slice indexing).
    pub fn row(&self, i: usize) -> &[f64] {
        assert!(i < self.rows, "row {i} of {} joint rows", self.rows);
        &self.data[i * self.dof..(i + 1) * self.dof]
    }

    /// Row `i`, or `None` past the end.
    pub fn get(&self, i: usize) -> Option<&[f64]> {
        (i < self.rows).then(|| &self.data[i * self.dof..(i + 1) * self.dof])
    }

    /// Every row in order.
    pub fn iter(&self) -> RowIter<'_> {
        RowIter {
            data: &self.data,
            dof: self.dof,
            next: 0,
            end: self.rows,
        }
    }

    /// The values, row-major (`len() * dof()` of them).
    pub fn as_flat(&self) -> &[f64] {
        &self.data
    }

    /// The values of rows `range`, row-major.
    pub fn flat_rows(&self, range: std::ops::Range<usize>) -> &[f64] {
        &self.data[range.start * self.dof..range.end * self.dof]
    }

    /// Append a row (panics if it does not have `dof` values: a programming error, never a
    /// property of the data, whose rows are checked by the loaders). The first row pushed
    /// into an empty default set gives it its `dof`.
    pub fn push(&mut self, row: &[f64]) {
        if self.rows == 0 && self.data.is_empty() {
            self.dof = row.len();
        }
        assert_eq!(row.len(), self.dof, "a joint row of the wrong length");
        self.data.extend_from_slice(row);
        self.rows += 1;
    }

    /// Append the rows of `other` (panics if its `dof` differs and both have rows).
    pub fn append(&mut self, other: &JointRows) {
        if other.rows == 0 {
            return;
        }
        if self.rows == 0 && self.data.is_empty() {
            self.dof = other.dof;
        }
        assert_eq!(self.dof, other.dof, "joint rows of different lengths");
        self.data.extend_from_slice(&other.data);
        self.rows += other.rows;
    }

    /// The rows `rows` (in that order) as a new set.
    pub fn select(&self, rows: &[usize]) -> JointRows {
        let mut out = JointRows::with_capacity(self.dof, rows.len());
        for &r in rows {
            out.push(self.row(r));
        }
        out
    }

    /// The rows as per-row vectors (for small sets and callers that keep vectors).
    pub fn to_vecs(&self) -> Vec<Vec<f64>> {
        self.iter().map(<[f64]>::to_vec).collect()
    }
}

impl std::ops::Index<usize> for JointRows {
    type Output = [f64];
    fn index(&self, i: usize) -> &[f64] {
        self.row(i)
    }
}

/// Equal to per-row vectors holding the same rows (for tests and small callers).
impl PartialEq<Vec<Vec<f64>>> for JointRows {
    fn eq(&self, other: &Vec<Vec<f64>>) -> bool {
        self.rows == other.len() && self.iter().zip(other).all(|(a, b)| a == b.as_slice())
    }
}

impl<'a> IntoIterator for &'a JointRows {
    type Item = &'a [f64];
    type IntoIter = RowIter<'a>;
    fn into_iter(self) -> RowIter<'a> {
        self.iter()
    }
}

/// The rows of a [`JointRows`] in order ([`JointRows::iter`]).
#[derive(Debug, Clone)]
pub struct RowIter<'a> {
    data: &'a [f64],
    dof: usize,
    next: usize,
    end: usize,
}

impl<'a> Iterator for RowIter<'a> {
    type Item = &'a [f64];
    fn next(&mut self) -> Option<&'a [f64]> {
        (self.next < self.end).then(|| {
            let i = self.next;
            self.next += 1;
            &self.data[i * self.dof..(i + 1) * self.dof]
        })
    }
    fn size_hint(&self) -> (usize, Option<usize>) {
        let n = self.end - self.next;
        (n, Some(n))
    }
}

impl ExactSizeIterator for RowIter<'_> {}

impl DoubleEndedIterator for RowIter<'_> {
    fn next_back(&mut self) -> Option<Self::Item> {
        (self.next < self.end).then(|| {
            self.end -= 1;
            &self.data[self.end * self.dof..(self.end + 1) * self.dof]
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_round_trip_and_bounds() {
        let v = vec![vec![1.0, 2.0], vec![3.0, 4.0], vec![5.0, 6.0]];
        let r = JointRows::from_vecs(&v).unwrap();
        assert_eq!((r.len(), r.dof()), (3, 2));
        assert_eq!(r.to_vecs(), v);
        assert_eq!(&r[1], &[3.0, 4.0]);
        assert_eq!(r.get(3), None);
        assert_eq!(
            r.select(&[2, 0]).to_vecs(),
            vec![v[2].clone(), v[0].clone()]
        );
        assert_eq!(r.flat_rows(1..3), &[3.0, 4.0, 5.0, 6.0]);
        assert!(JointRows::from_vecs(&[vec![1.0], vec![1.0, 2.0]]).is_none());
        assert!(JointRows::from_flat(2, vec![1.0; 3]).is_none());
        assert_eq!(JointRows::from_flat(2, vec![1.0; 4]).unwrap().len(), 2);
        assert!(JointRows::from_flat(0, vec![1.0]).is_none());
        let mut a = JointRows::default();
        a.append(&r);
        a.append(&JointRows::new(7));
        assert_eq!(a, r);
        assert_eq!(a.iter().next_back(), Some(&[5.0, 6.0][..]));
    }
}
