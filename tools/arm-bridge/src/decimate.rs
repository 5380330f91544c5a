//! `--rate`: which ticks are forwarded. A tick is kept when it is the first of its 1/rate
//! bucket of plant time, so every channel keeps the same ticks (a sensor sample, its
//! estimate and its command) and the rate holds whatever the loop's rate is.

/// Per-channel decimation to `rate_hz` (`None`: every sample).
#[derive(Debug, Clone)]
pub struct Decimator {
    rate_hz: Option<f64>,
    last_bucket: Option<u64>,
}

impl Decimator {
    /// Keeps at most `rate_hz` samples per second of plant time.
    pub fn new(rate_hz: Option<f64>) -> Self {
        Self {
            rate_hz,
            last_bucket: None,
        }
    }

    /// Whether the sample at plant time `t_s` is forwarded.
    pub fn keep(&mut self, t_s: f64) -> bool {
        let Some(rate) = self.rate_hz else {
            return true;
        };
        // The nudge keeps t = k / rate in bucket k despite rounding of k * period.
        let bucket = (t_s * rate + 1e-6).floor().max(0.0) as u64;
        if self.last_bucket.is_some_and(|b| bucket <= b) {
            return false;
        }
        self.last_bucket = Some(bucket);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_sample_per_bucket_and_the_same_ticks_on_every_channel() {
        let (mut a, mut b) = (Decimator::new(Some(100.0)), Decimator::new(Some(100.0)));
        let kept: Vec<u64> = (0..1000u64)
            .filter(|&k| {
                let t = k as f64 * 1e-3;
                let ka = a.keep(t);
                assert_eq!(ka, b.keep(t));
                ka
            })
            .collect();
        assert_eq!(kept.len(), 100);
        assert!(
            kept.iter().enumerate().all(|(i, &k)| k == 10 * i as u64),
            "{kept:?}"
        );
        let mut all = Decimator::new(None);
        assert!((0..10).all(|k| all.keep(k as f64)));
        // A lost sample moves the kept tick within the bucket, never doubles a bucket.
        let mut c = Decimator::new(Some(100.0));
        let got: Vec<u64> = [0u64, 11, 12, 19, 20]
            .into_iter()
            .filter(|&k| c.keep(k as f64 * 1e-3))
            .collect();
        assert_eq!(got, [0, 11, 20]);
    }
}
