//! The progress line's rate and time left: measured over a recent window of wall time, not
//! averaged since the start. The average since the start counts the prefill (thousands of
//! frames a second from the random policy) as training speed and so promised a 23-hour run
//! in 38 minutes; a recent window follows the run's speed as it is now, and changes in it
//! (an eval, a slower phase) are forgotten after the window.

use std::collections::VecDeque;

/// Wall time the rate is measured over (5 minutes): at the default preset's ~0.15 updates a
/// second that is ~45 updates, enough to smooth one update's jitter.
pub const RATE_WINDOW_S: f64 = 300.0;

/// Shortest span the rate is given over: below it one slow or fast update would be the
/// estimate.
pub const MIN_SPAN_S: f64 = 5.0;

/// (time, count) samples of a monotone count (frames or updates) over the last `window`
/// seconds of a monotone clock.
#[derive(Debug, Clone)]
pub struct RecentRate {
    window: f64,
    samples: VecDeque<(f64, u64)>,
}

impl RecentRate {
    pub fn new(window: f64) -> RecentRate {
        RecentRate {
            window,
            samples: VecDeque::new(),
        }
    }

    /// Records `count` at time `t` (seconds). Samples older than the window are dropped,
    /// except the newest of them, so the span measured covers the whole window.
    pub fn push(&mut self, t: f64, count: u64) {
        self.samples.push_back((t, count));
        while self.samples.len() > 2 && self.samples[1].0 <= t - self.window {
            self.samples.pop_front();
        }
    }

    /// Counts per second over the window; `None` until it spans [`MIN_SPAN_S`].
    pub fn rate(&self) -> Option<f64> {
        let (&(t0, c0), &(t1, c1)) = (self.samples.front()?, self.samples.back()?);
        let span = t1 - t0;
        (span >= MIN_SPAN_S).then(|| c1.saturating_sub(c0) as f64 / span)
    }

    /// Seconds until `left` more counts at the recent rate; `None` while it is unknown or 0.
    pub fn eta(&self, left: u64) -> Option<f64> {
        self.rate().filter(|&r| r > 0.0).map(|r| left as f64 / r)
    }
}

/// "1h05m", "3m07s", "2d04h": time left for the progress line.
pub fn format_eta(secs: f64) -> String {
    if !secs.is_finite() || secs < 0.0 {
        return "–".into();
    }
    let s = secs.round() as u64;
    if s >= 86_400 {
        format!("{}d{:02}h", s / 86_400, (s % 86_400) / 3600)
    } else if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else {
        format!("{}m{:02}s", s / 60, s % 60)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A scripted clock: a fast phase (1 000 frames/s, as a prefill) then training at 1.2
    /// frames/s (0.15 updates/s × 8 frames, the figures) — the estimate follows the
    /// training rate once the window has passed, never the average since the start.
    #[test]
    fn eta_follows_the_recent_rate_not_the_average() {
        let mut r = RecentRate::new(RATE_WINDOW_S);
        assert_eq!(r.rate(), None, "no samples, no rate");
        // A fast phase: 10 000 frames in 10 s.
        let mut t = 0.0;
        let mut frames = 0u64;
        while frames < 10_000 {
            t += 1.0;
            frames += 1000;
            r.push(t, frames);
        }
        assert!((r.rate().expect("a rate") - 1000.0).abs() < 1e-9);
        // Training without a reset: the window still holds the prefill for 300 s, then
        // forgets it.
        for _ in 0..100 {
            t += 1.0 / 0.15;
            frames += 8;
            r.push(t, frames);
        }
        let rate = r.rate().expect("a rate");
        assert!((rate - 1.2).abs() < 1e-6, "rate {rate}");
        let left = 100_000 - frames;
        let eta = r.eta(left).expect("an eta");
        assert!((eta - left as f64 / 1.2).abs() < 1e-3, "eta {eta}");
        // 89 200 frames left at 1.2 a second: 20.6 hours, where the average since the
        // start (16 frames/s) says 1.5.
        assert_eq!(format_eta(eta), "20h38m");
        let average = frames as f64 / t;
        assert!(
            average > 5.0 * rate,
            "the average since the start is the wrong figure"
        );
    }

    #[test]
    fn short_spans_and_stalls_give_no_estimate() {
        let mut r = RecentRate::new(RATE_WINDOW_S);
        r.push(10.0, 5000);
        assert_eq!(r.rate(), None, "one sample");
        r.push(11.0, 5005);
        assert_eq!(r.rate(), None, "a 1 s span is below MIN_SPAN_S");
        r.push(20.0, 5010);
        assert!((r.rate().expect("a rate") - 1.0).abs() < 1e-12);
        assert_eq!(r.eta(0), Some(0.0));
        // A stalled count: no estimate rather than an infinite one.
        let mut s = RecentRate::new(RATE_WINDOW_S);
        s.push(0.0, 7);
        s.push(60.0, 7);
        assert_eq!(s.eta(10), None);
    }

    #[test]
    fn the_window_keeps_one_sample_at_its_start() {
        let mut r = RecentRate::new(10.0);
        for i in 0..=100 {
            r.push(i as f64, i * 3);
        }
        // Samples at 90..=100 s: the rate over exactly the last 10 s.
        assert_eq!(r.samples.front().map(|s| s.0), Some(90.0));
        assert!((r.rate().expect("a rate") - 3.0).abs() < 1e-12);
    }

    #[test]
    fn eta_formats() {
        assert_eq!(format_eta(187.0), "3m07s");
        assert_eq!(format_eta(3900.0), "1h05m");
        assert_eq!(format_eta(2.0 * 86_400.0 + 4.0 * 3600.0 + 5.0), "2d04h");
        assert_eq!(format_eta(f64::NAN), "–");
    }
}
