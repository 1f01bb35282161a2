//! Gaze / frame synchronisation (SPEC section 5; domain.md 2.2).
//!
//! Gaze arrives at 50-100 Hz (Tobii Glasses 3) or up to 200 Hz (Pupil Neon), scene frames at
//! 25-30 fps, on the same recording clock. A [`GazeBuffer`] holds a session's recent samples in
//! time order and pairs each frame with the sample nearest to it in time, if one lies within the
//! tolerance (glassesTools' `timestamps_to_frame_number(mode='nearest')` in reverse: nearest
//! sample per frame). A frame may also carry its own gaze, which wins.
//!
//! Samples are kept for [`GazeBuffer::horizon_s`] behind the newest one, up to a fixed count, so a
//! session's memory is bounded however long it runs.

use std::collections::VecDeque;

use gazegate_recording::pairing::nearest_index;

use crate::gate::GazePoint;

/// One timestamped gaze sample (coordinates NaN for a missing sample).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimedGaze {
    /// Seconds on the recording clock.
    pub t_s: f64,
    /// The point.
    pub point: GazePoint,
}

/// How a frame got its gaze.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pairing {
    /// The frame carried it.
    Carried(GazePoint),
    /// The nearest buffered sample, `dt_s` = sample time - frame time.
    Nearest {
        /// The sample.
        point: GazePoint,
        /// Sample minus frame time.
        dt_s: f64,
    },
    /// No sample within the tolerance.
    None,
}

impl Pairing {
    /// The gaze point, if any.
    pub fn point(&self) -> Option<GazePoint> {
        match *self {
            Self::Carried(p) | Self::Nearest { point: p, .. } => Some(p),
            Self::None => None,
        }
    }
}

/// One request's gaze samples, ready to merge: time-ordered, samples without a finite time
/// dropped, one per timestamp (the last sent). Built before the session is locked.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GazeBatch(Vec<TimedGaze>);

impl GazeBatch {
    /// Order `samples` for [`GazeBuffer::merge`].
    pub fn new(samples: &[TimedGaze]) -> Self {
        let mut v: Vec<_> = samples
            .iter()
            .copied()
            .filter(|s| s.t_s.is_finite())
            .collect();
        // Stable: of samples at one time, the last sent ends last, and is the one kept.
        v.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        let mut out: Vec<TimedGaze> = Vec::with_capacity(v.len());
        for s in v {
            match out.last_mut() {
                Some(last) if last.t_s == s.t_s => *last = s,
                _ => out.push(s),
            }
        }
        Self(out)
    }

    /// Samples with a finite time (distinct times).
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The first and last time, if it holds any sample.
    pub fn span(&self) -> Option<(f64, f64)> {
        Some((self.0.first()?.t_s, self.0.last()?.t_s))
    }
}

/// A bounded, time-ordered buffer of gaze samples.
#[derive(Debug, Clone)]
pub struct GazeBuffer {
    samples: VecDeque<TimedGaze>,
    capacity: usize,
    horizon_s: f64,
}

impl Default for GazeBuffer {
    /// 2 s of history, at most 1000 samples (5 s at 200 Hz).
    fn default() -> Self {
        Self::new(1000, 2.0)
    }
}

impl GazeBuffer {
    /// A buffer of at most `capacity` samples reaching `horizon_s` behind the newest.
    pub fn new(capacity: usize, horizon_s: f64) -> Self {
        Self {
            samples: VecDeque::with_capacity(capacity.min(1024)),
            capacity: capacity.max(1),
            horizon_s,
        }
    }

    /// How far back samples are kept.
    pub fn horizon_s(&self) -> f64 {
        self.horizon_s
    }

    /// Samples held.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether no sample is held.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Add one sample (any order; samples with a non-finite time are dropped and `false` is
    /// returned). A sample at the same time as a held one replaces it.
    pub fn push(&mut self, sample: TimedGaze) -> bool {
        if !sample.t_s.is_finite() {
            return false;
        }
        // Usually appended at the back; out-of-order samples are inserted in place.
        let at = self.samples.partition_point(|s| s.t_s < sample.t_s);
        match self.samples.get_mut(at) {
            Some(s) if s.t_s == sample.t_s => *s = sample,
            _ => self.samples.insert(at, sample),
        }
        let newest = self.samples.back().map_or(sample.t_s, |s| s.t_s);
        while self
            .samples
            .front()
            .is_some_and(|s| s.t_s < newest - self.horizon_s)
            || self.samples.len() > self.capacity
        {
            self.samples.pop_front();
        }
        true
    }

    /// Merge a whole batch in one pass (what a request's samples go through: a batch of n
    /// inserted one by one into the middle would cost n shifts of the buffer each). Ends as
    /// [`GazeBuffer::push`] of each sample in order would: a batch sample at the time of a held
    /// one replaces it, then the horizon and the count are applied.
    pub fn merge(&mut self, batch: &GazeBatch) {
        let incoming = &batch.0;
        let Some(first) = incoming.first() else {
            return;
        };
        if self.samples.back().is_none_or(|s| s.t_s < first.t_s) {
            self.samples.extend(incoming.iter().copied());
        } else {
            let held = std::mem::take(&mut self.samples);
            let mut merged = VecDeque::with_capacity(held.len() + incoming.len());
            let (mut a, mut b) = (
                held.into_iter().peekable(),
                incoming.iter().copied().peekable(),
            );
            loop {
                let next = match (a.peek(), b.peek()) {
                    (Some(h), Some(n)) if h.t_s < n.t_s => a.next(),
                    (Some(h), Some(n)) if h.t_s == n.t_s => {
                        a.next();
                        b.next()
                    }
                    (Some(_), Some(_)) | (None, Some(_)) => b.next(),
                    (Some(_), None) => a.next(),
                    (None, None) => break,
                };
                merged.extend(next);
            }
            self.samples = merged;
        }
        let newest = self.samples.back().map_or(f64::NEG_INFINITY, |s| s.t_s);
        let keep_from = self
            .samples
            .partition_point(|s| s.t_s < newest - self.horizon_s)
            .max(self.samples.len().saturating_sub(self.capacity));
        self.samples.drain(..keep_from);
    }

    /// The sample nearest to `t_s` within `tolerance_s` (ties: the earlier sample; the rule
    /// `dataset extract` pairs with too).
    pub fn nearest(&self, t_s: f64, tolerance_s: f64) -> Option<TimedGaze> {
        let samples = &self.samples;
        nearest_index(samples.len(), |i| samples[i].t_s, t_s, tolerance_s).map(|i| samples[i])
    }

    /// Pair a frame at `t_s`: its own gaze if it carries one, else the nearest sample.
    pub fn pair(&self, t_s: f64, carried: Option<GazePoint>, tolerance_s: f64) -> Pairing {
        if let Some(p) = carried {
            return Pairing::Carried(p);
        }
        match self.nearest(t_s, tolerance_s) {
            Some(s) => Pairing::Nearest {
                point: s.point,
                dt_s: s.t_s - t_s,
            },
            None => Pairing::None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(t_s: f64, x: f64) -> TimedGaze {
        TimedGaze {
            t_s,
            point: GazePoint::normalized(x, 0.5),
        }
    }

    /// A 50 Hz stream starting at 0.
    fn stream_50hz(n: usize) -> GazeBuffer {
        let mut b = GazeBuffer::default();
        for i in 0..n {
            b.push(at(i as f64 * 0.02, i as f64));
        }
        b
    }

    #[test]
    fn a_frame_pairs_with_the_nearest_sample() {
        let b = stream_50hz(10);
        // A 25 fps frame at 0.047 s lies between the samples at 0.04 and 0.06: 0.04 is nearer.
        assert_eq!(b.nearest(0.047, 0.02).map(|s| s.t_s), Some(0.04));
        assert_eq!(b.nearest(0.053, 0.02).map(|s| s.t_s), Some(0.06));
        // Binary-exact times for the tie: samples at 0.5 and 1.5, frame at 1.0.
        let mut t = GazeBuffer::default();
        t.push(at(0.5, 0.0));
        t.push(at(1.5, 1.0));
        assert_eq!(
            t.nearest(1.0, 0.5).map(|s| s.t_s),
            Some(0.5),
            "a tie goes to the earlier sample"
        );
    }

    #[test]
    fn beyond_the_tolerance_there_is_no_pairing() {
        let b = stream_50hz(10); // samples 0 .. 0.18 s
        assert_eq!(b.nearest(0.199, 0.02).map(|s| s.t_s), Some(0.18));
        assert_eq!(
            b.nearest(0.2001, 0.02),
            None,
            "20.1 ms after the last sample"
        );
        // The tolerance itself is inside (binary-exact times).
        let mut e = GazeBuffer::default();
        e.push(at(0.25, 0.0));
        assert!(e.nearest(0.375, 0.125).is_some());
        assert!(e.nearest(0.375 + 1e-9, 0.125).is_none());
        assert_eq!(b.nearest(-0.021, 0.02), None, "before the first sample");
        assert_eq!(
            GazeBuffer::default().nearest(0.0, 1.0),
            None,
            "empty buffer"
        );
        assert_eq!(b.pair(0.5, None, 0.02), Pairing::None);
    }

    #[test]
    fn carried_gaze_wins_over_the_buffer() {
        let b = stream_50hz(10);
        let own = GazePoint::pixels(1.0, 2.0);
        assert_eq!(b.pair(0.04, Some(own), 0.02), Pairing::Carried(own));
        let Pairing::Nearest { point, dt_s } = b.pair(0.041, None, 0.02) else {
            panic!()
        };
        assert_eq!(point.x, 2.0);
        assert!((dt_s + 0.001).abs() < 1e-12);
    }

    #[test]
    fn out_of_order_and_duplicate_samples_keep_time_order() {
        let mut b = GazeBuffer::default();
        for t in [0.04, 0.0, 0.02, 0.02] {
            b.push(at(t, t * 100.0));
        }
        assert_eq!(b.len(), 3, "the duplicate replaced its twin");
        assert_eq!(b.nearest(0.019, 0.005).map(|s| s.t_s), Some(0.02));
        assert!(
            !b.push(at(f64::NAN, 0.0)),
            "a sample without a time is dropped"
        );
        assert_eq!(b.len(), 3);
    }

    #[test]
    fn a_missing_sample_pairs_and_stays_missing() {
        let mut b = GazeBuffer::default();
        b.push(TimedGaze {
            t_s: 1.0,
            point: GazePoint::MISSING,
        });
        let p = b.pair(1.0, None, 0.02).point().unwrap();
        assert!(p.x.is_nan(), "the gate sees it and reports it as invalid");
    }

    #[test]
    fn the_buffer_is_bounded_in_time_and_count() {
        let mut b = GazeBuffer::new(1000, 0.5);
        for i in 0..200 {
            b.push(at(i as f64 * 0.01, 0.0)); // 100 Hz for 2 s
        }
        assert_eq!(b.len(), 51, "0.5 s of 100 Hz samples, both ends included");
        assert_eq!(b.nearest(1.0, 0.02), None, "old samples are gone");
        let mut small = GazeBuffer::new(4, 100.0);
        for i in 0..10 {
            small.push(at(i as f64, 0.0));
        }
        assert_eq!(small.len(), 4);
    }

    #[test]
    fn a_merged_batch_ends_as_pushing_each_sample_would() {
        // Out of order, duplicates (within the batch and with held samples), a NaN time, spread
        // beyond the horizon and the count: the merge must equal one push per sample.
        let held: Vec<_> = (0..30).map(|i| at(i as f64 * 0.05, i as f64)).collect();
        let mut batch: Vec<_> = (0..400)
            .map(|i| at(((i * 37) % 200) as f64 * 0.013, 1000.0 + i as f64))
            .collect();
        batch.push(at(f64::NAN, 0.0));
        batch.push(at(0.5, -1.0));
        for (capacity, horizon) in [(1000, 2.0), (50, 100.0), (1000, 0.3)] {
            let (mut one_by_one, mut merged) = (
                GazeBuffer::new(capacity, horizon),
                GazeBuffer::new(capacity, horizon),
            );
            for &g in &held {
                one_by_one.push(g);
                merged.push(g);
            }
            let accepted = batch.iter().filter(|&&g| one_by_one.push(g)).count();
            let b = GazeBatch::new(&batch);
            merged.merge(&b);
            assert_eq!(
                merged.samples, one_by_one.samples,
                "capacity {capacity}, horizon {horizon}"
            );
            assert_eq!(
                accepted,
                batch.len() - 1,
                "every sample with a time is accepted"
            );
            assert!(
                b.len() < accepted,
                "duplicates collapse in the batch: {}",
                b.len()
            );
        }
        // The common case, a batch newer than everything held, appends.
        let mut b = stream_50hz(5);
        b.merge(&GazeBatch::new(&[at(0.2, 9.0), at(0.3, 9.0)]));
        assert_eq!(b.len(), 7);
    }
}
