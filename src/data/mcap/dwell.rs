//! Dwell detection: a streaming detector of the stationary intervals of a joint-state stream
//! (3-sample median filter, central-difference speed, trimmed means; see [`crate::mcap`]).

use std::collections::VecDeque;

/// How stationary dwells are found in a joint-state stream (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DwellOptions {
    /// Largest joint speed still counted as stationary, rad/s (m/s for prismatic joints).
    /// Default 0.01.
    pub speed_threshold: f64,
    /// Shortest stationary interval that is a dwell, s. Default 0.5.
    pub min_duration: f64,
    /// Time cut at both ends of a dwell before averaging, s. Default 0.1. Must be less than
    /// half of `min_duration`.
    pub trim: f64,
}

impl Default for DwellOptions {
    fn default() -> Self {
        DwellOptions {
            speed_threshold: 0.01,
            min_duration: 0.5,
            trim: 0.1,
        }
    }
}

/// Half width of the central-difference window used for the joint speed, s:
/// `min(0.05, min_duration / 4)`.
pub fn speed_half_window(opts: &DwellOptions) -> f64 {
    (0.05f64).min(opts.min_duration / 4.0)
}

/// One stationary interval of the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct Dwell {
    /// Log time of the first stationary sample of the interval, s.
    pub start: f64,
    /// Log time of the last stationary sample of the interval, s.
    pub end: f64,
    /// Number of samples averaged into `q` (those in `[start + trim, end - trim]`).
    pub samples: usize,
    /// Mean joint vector, in the caller's joint order (rad, or m for prismatic joints).
    pub q: Vec<f64>,
    /// The label active at the dwell (see the module documentation), if a label topic was given.
    pub label: Option<String>,
}

/// Samples (time + joint vector) in a FIFO without per-sample allocation.
#[derive(Debug, Default)]
struct Ring {
    n: usize,
    t: VecDeque<f64>,
    q: VecDeque<f64>,
}

impl Ring {
    fn new(n: usize) -> Self {
        Ring {
            n,
            t: VecDeque::new(),
            q: VecDeque::new(),
        }
    }
    fn len(&self) -> usize {
        self.t.len()
    }
    fn push(&mut self, t: f64, q: &[f64]) {
        self.t.push_back(t);
        self.q.extend(q.iter().copied());
    }
    fn pop_front(&mut self) {
        self.t.pop_front();
        self.q.drain(..self.n);
    }
    fn t(&self, i: usize) -> f64 {
        self.t[i]
    }
    fn q(&self, i: usize, j: usize) -> f64 {
        self.q[i * self.n + j]
    }
    fn clear(&mut self) {
        self.t.clear();
        self.q.clear();
    }
}

/// A stationary run being accumulated.
#[derive(Debug)]
struct Candidate {
    start: f64,
    last: f64,
    /// Samples past `start + trim` not yet known to be `trim` before the end.
    pending: Ring,
    reference: Vec<f64>,
    sum: Vec<f64>,
    count: usize,
    first_avg: f64,
    last_avg: f64,
}

/// A finished dwell in relative time.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct RawDwell {
    pub(super) start: f64,
    pub(super) end: f64,
    /// Middle of the averaged samples.
    pub(super) mid: f64,
    pub(super) samples: usize,
    pub(super) q: Vec<f64>,
}

/// Streaming dwell detector (see the module documentation).
#[derive(Debug)]
pub(super) struct Detector {
    n: usize,
    threshold: f64,
    min_duration: f64,
    trim: f64,
    half_window: f64,
    /// Samples around the next one to evaluate.
    win: Ring,
    /// Index in `win` of the next sample to evaluate.
    center: usize,
    last_speed: Option<f64>,
    /// Reused buffer for the sample being evaluated.
    scratch: Vec<f64>,
    candidate: Option<Candidate>,
    spare: Option<Candidate>,
    pub(super) dwells: Vec<RawDwell>,
    // Statistics for the no-dwell error.
    pub(super) first_t: Option<f64>,
    pub(super) last_t: f64,
    recent_t: VecDeque<f64>,
    peak: VecDeque<(f64, f64)>,
    pub(super) quietest_peak: f64,
    pub(super) longest_still: f64,
    pub(super) min_speed: f64,
    pub(super) too_short_after_trim: usize,
    /// The last raw samples (time, joints) for the 3-sample median filter, oldest first.
    raw: VecDeque<(f64, Vec<f64>)>,
    /// Reused buffer of the median sample.
    median: Vec<f64>,
}

impl Detector {
    pub(super) fn new(n: usize, opts: &DwellOptions) -> Self {
        Detector {
            n,
            threshold: opts.speed_threshold,
            min_duration: opts.min_duration,
            trim: opts.trim,
            half_window: speed_half_window(opts),
            win: Ring::new(n),
            center: 0,
            last_speed: None,
            scratch: Vec::new(),
            candidate: None,
            spare: None,
            dwells: Vec::new(),
            first_t: None,
            last_t: 0.0,
            recent_t: VecDeque::new(),
            peak: VecDeque::new(),
            quietest_peak: f64::INFINITY,
            longest_still: 0.0,
            min_speed: f64::INFINITY,
            too_short_after_trim: 0,
            raw: VecDeque::with_capacity(3),
            median: Vec::new(),
        }
    }

    /// Add a raw sample; times must be non-decreasing. Each joint goes through a 3-sample
    /// median filter first (the first and last samples pass unchanged), so one corrupt
    /// sample (a flipped bit, an encoder glitch) neither splits a dwell nor shifts its mean.
    pub(super) fn push(&mut self, t: f64, q: &[f64]) {
        debug_assert_eq!(q.len(), self.n);
        let mut buf = if self.raw.len() == 3 {
            self.raw.pop_front().map(|(_, b)| b).unwrap_or_default()
        } else {
            Vec::with_capacity(self.n)
        };
        buf.clear();
        buf.extend_from_slice(q);
        self.raw.push_back((t, buf));
        match self.raw.len() {
            1 => self.push_filtered(t, q),
            3 => {
                let mut m = std::mem::take(&mut self.median);
                m.clear();
                let (a, b, c) = (&self.raw[0].1, &self.raw[1].1, &self.raw[2].1);
                m.extend((0..self.n).map(|j| median3(a[j], b[j], c[j])));
                let tm = self.raw[1].0;
                self.push_filtered(tm, &m);
                self.median = m;
            }
            _ => {}
        }
    }

    /// Add a filtered sample.
    fn push_filtered(&mut self, t: f64, q: &[f64]) {
        debug_assert_eq!(q.len(), self.n);
        self.first_t.get_or_insert(t);
        self.last_t = t;
        self.win.push(t, q);
        while self.center + 1 < self.win.len() && t > self.win.t(self.center) + self.half_window {
            self.evaluate();
        }
    }

    /// Evaluate all remaining samples and close the last run.
    pub(super) fn finish(&mut self) {
        // The last raw sample (not yet passed on unless it was the only one).
        if self.raw.len() >= 2
            && let Some((t, q)) = self.raw.pop_back()
        {
            self.push_filtered(t, &q);
        }
        self.raw.clear();
        while self.center < self.win.len() {
            self.evaluate();
        }
        self.close();
    }

    /// Speed of the sample at `center`, then hand it to the run logic.
    fn evaluate(&mut self) {
        let c = self.center;
        let w = &self.win;
        let tc = w.t(c);
        let mut l = 0;
        while l < c && w.t(l) < tc - self.half_window {
            l += 1;
        }
        if l == c && c > 0 {
            l = c - 1;
        }
        // The last sample within +half_window (at least the next one); scanning from the newest
        // sample is O(1) while streaming, as `push` evaluates as soon as a sample passes it.
        let mut r = w.len() - 1;
        while r > c + 1 && w.t(r) > tc + self.half_window {
            r -= 1;
        }
        let dt = w.t(r) - w.t(l);
        let speed = if r > l && dt > 0.0 {
            let mut m = 0.0f64;
            for j in 0..self.n {
                m = m.max((w.q(r, j) - w.q(l, j)).abs());
            }
            m / dt
        } else {
            self.last_speed.unwrap_or(f64::INFINITY)
        };
        self.last_speed = Some(speed);
        let mut q = std::mem::take(&mut self.scratch);
        q.clear();
        q.extend((0..self.n).map(|j| self.win.q(c, j)));
        self.feed(tc, &q, speed);
        self.scratch = q;
        self.center += 1;
        // Drop context no longer needed by later samples.
        while self.center >= 2
            && self.center < self.win.len()
            && self.win.t(0) < self.win.t(self.center) - self.half_window
        {
            self.win.pop_front();
            self.center -= 1;
        }
    }

    fn feed(&mut self, t: f64, q: &[f64], speed: f64) {
        self.statistics(t, speed);
        if speed < self.threshold {
            if self.candidate.is_none() {
                let mut cand = self.spare.take().unwrap_or_else(|| Candidate {
                    start: 0.0,
                    last: 0.0,
                    pending: Ring::new(self.n),
                    reference: Vec::new(),
                    sum: vec![0.0; self.n],
                    count: 0,
                    first_avg: 0.0,
                    last_avg: 0.0,
                });
                cand.start = t;
                cand.last = t;
                cand.pending.clear();
                cand.reference.clear();
                cand.sum.iter_mut().for_each(|s| *s = 0.0);
                cand.count = 0;
                self.candidate = Some(cand);
            }
            let trim = self.trim;
            let cand = self.candidate.as_mut().expect("candidate just set");
            cand.last = t;
            if t >= cand.start + trim {
                cand.pending.push(t, q);
            }
            while cand.pending.len() > 0 && cand.pending.t(0) <= t - trim {
                let tt = cand.pending.t(0);
                if cand.count == 0 {
                    cand.reference
                        .extend((0..cand.pending.n).map(|j| cand.pending.q(0, j)));
                    cand.first_avg = tt;
                }
                for j in 0..cand.pending.n {
                    cand.sum[j] += cand.pending.q(0, j) - cand.reference[j];
                }
                cand.count += 1;
                cand.last_avg = tt;
                cand.pending.pop_front();
            }
        } else {
            self.close();
        }
    }

    /// Close the current stationary run, keeping it if it is a dwell.
    fn close(&mut self) {
        let Some(cand) = self.candidate.take() else {
            return;
        };
        let duration = cand.last - cand.start;
        self.longest_still = self.longest_still.max(duration);
        if duration >= self.min_duration {
            if cand.count == 0 {
                self.too_short_after_trim += 1;
            } else {
                let k = cand.count as f64;
                let q = cand
                    .reference
                    .iter()
                    .zip(&cand.sum)
                    .map(|(r, s)| r + s / k)
                    .collect();
                self.dwells.push(RawDwell {
                    start: cand.start,
                    end: cand.last,
                    mid: 0.5 * (cand.first_avg + cand.last_avg),
                    samples: cand.count,
                    q,
                });
            }
        }
        self.spare = Some(cand);
    }

    /// Track the speeds seen, for the no-dwell error: lowest speed and lowest peak speed over
    /// any stretch of `min_duration` (sliding maximum with a monotonic queue).
    fn statistics(&mut self, t: f64, speed: f64) {
        self.min_speed = self.min_speed.min(speed);
        let d = self.min_duration;
        self.recent_t.push_back(t);
        while self.recent_t.len() >= 2 && self.recent_t[1] <= t - d {
            self.recent_t.pop_front();
        }
        while self.peak.back().is_some_and(|&(_, s)| s <= speed) {
            self.peak.pop_back();
        }
        self.peak.push_back((t, speed));
        let window_start = self.recent_t[0];
        while self.peak.front().is_some_and(|&(tt, _)| tt < window_start) {
            self.peak.pop_front();
        }
        if window_start <= t - d
            && let Some(&(_, s)) = self.peak.front()
        {
            self.quietest_peak = self.quietest_peak.min(s);
        }
    }

    /// Earliest time a future dwell's averaged samples can have.
    pub(super) fn earliest_future(&self) -> f64 {
        match &self.candidate {
            Some(c) => c.start,
            None => {
                if self.win.len() > 0 {
                    self.win.t(0)
                } else {
                    self.last_t
                }
            }
        }
    }
}

/// The median of three numbers.
fn median3(a: f64, b: f64, c: f64) -> f64 {
    a.max(b).min(a.min(b).max(c))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::no_dwell_advice;

    /// Run the detector over `(t, q)` samples.
    fn detect(samples: &[(f64, Vec<f64>)], opts: &DwellOptions) -> Detector {
        let mut d = Detector::new(samples[0].1.len(), opts);
        for (t, q) in samples {
            d.push(*t, q);
        }
        d.finish();
        d
    }

    fn noisy(t: f64, k: u64, q: f64) -> f64 {
        // Deterministic ±2e-6 noise.
        let h = (t.to_bits() ^ k).wrapping_mul(0x9E3779B97F4A7C15);
        q + 2e-6 * ((h >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0)
    }

    #[test]
    fn detector_finds_dwells_at_both_ends_and_averages_after_trimming() {
        // 0-1 s still at 0, 1-2 s ramp to 1 rad (1 rad/s), 2-3 s still at 1 (to the end).
        let samples: Vec<_> = (0..375)
            .map(|i| {
                let t = i as f64 / 125.0;
                let q = if t < 1.0 {
                    0.0
                } else if t < 2.0 {
                    t - 1.0
                } else {
                    1.0
                };
                (t, vec![noisy(t, 1, q), noisy(t, 2, -q)])
            })
            .collect();
        let d = detect(&samples, &DwellOptions::default());
        assert_eq!(d.dwells.len(), 2, "{:?}", d.dwells);
        let (a, b) = (&d.dwells[0], &d.dwells[1]);
        assert_eq!(a.start, 0.0);
        // The ±50 ms speed window smears the ramp start by up to 50 ms.
        assert!(a.end > 0.94 && a.end < 1.0, "{}", a.end);
        assert!(b.start > 2.0 && b.start < 2.06, "{}", b.start);
        assert!((b.end - 2.992).abs() < 1e-9);
        for dw in [a, b] {
            let expected = ((dw.end - dw.start - 0.2) * 125.0).round() as usize + 1;
            assert!(
                dw.samples.abs_diff(expected) <= 1,
                "{} vs {expected}",
                dw.samples
            );
        }
        assert!(a.q[0].abs() < 1e-6 && a.q[1].abs() < 1e-6);
        assert!((b.q[0] - 1.0).abs() < 1e-6 && (b.q[1] + 1.0).abs() < 1e-6);
    }

    #[test]
    fn detector_ignores_short_pauses_and_reports_speeds() {
        // Moving at 0.1 rad/s with a 0.3 s pause: no dwell with min_duration 0.5.
        let samples: Vec<_> = (0..500)
            .map(|i| {
                let t = i as f64 / 125.0;
                let q = if t < 2.0 {
                    0.1 * t
                } else if t < 2.3 {
                    0.2
                } else {
                    0.2 + 0.1 * (t - 2.3)
                };
                (t, vec![q])
            })
            .collect();
        let d = detect(&samples, &DwellOptions::default());
        assert!(d.dwells.is_empty());
        assert!(
            d.longest_still > 0.15 && d.longest_still < 0.3,
            "{}",
            d.longest_still
        );
        assert!((d.quietest_peak - 0.1).abs() < 1e-9, "{}", d.quietest_peak);
        assert!(d.min_speed < 1e-12);
        // Accepted with a shorter min_duration.
        let opts = DwellOptions {
            min_duration: 0.2,
            trim: 0.05,
            ..Default::default()
        };
        let d = detect(&samples, &opts);
        assert_eq!(d.dwells.len(), 1);
        assert!((d.dwells[0].q[0] - 0.2).abs() < 1e-12);
    }

    #[test]
    fn detector_handles_low_rates_and_repeated_timestamps() {
        // 2 Hz: a 3 s dwell keeps samples after trimming 0.1 s.
        let samples: Vec<_> = (0..12)
            .map(|i| {
                (
                    i as f64 * 0.5,
                    vec![if i < 7 { 1.0 } else { 1.0 + i as f64 }],
                )
            })
            .collect();
        let d = detect(&samples, &DwellOptions::default());
        assert_eq!(d.dwells.len(), 1);
        assert_eq!(d.dwells[0].q, vec![1.0]);
        // Duplicated timestamps do not break a dwell.
        let samples: Vec<_> = (0..200)
            .map(|i| ((i / 2) as f64 / 125.0, vec![0.3]))
            .collect();
        let d = detect(&samples, &DwellOptions::default());
        assert_eq!(d.dwells.len(), 1);
        // A single sample is no dwell.
        let d = detect(&[(0.0, vec![0.0])], &DwellOptions::default());
        assert!(d.dwells.is_empty());
    }

    #[test]
    fn no_dwell_advice_names_the_thresholds() {
        let s = no_dwell_advice(0.01, 0.5, 0.1, 0.02, 0.3, 1e-5, 0);
        assert!(
            s.contains("Raise speed_threshold above 2.000e-2")
                && s.contains("lower min_duration below 0.300"),
            "{s}"
        );
        let s = no_dwell_advice(0.01, 0.5, 0.1, f64::INFINITY, 0.0, 1e-5, 0);
        assert!(s.contains("shorter than min_duration"), "{s}");
        let s = no_dwell_advice(0.01, 0.5, 0.2, 0.001, 3.0, 1e-5, 2);
        assert!(s.contains("lower trim"), "{s}");
    }
}
