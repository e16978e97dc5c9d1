//! Shared helpers for the netsim integration tests.
#![allow(dead_code)]

use teleop_netsim::{DelayLine, Delivery, LinkConfig};
use teleop_protocol::Time;

/// Pushes packet `i` (size `size_bytes`) at `i * spacing` for `i < count`,
/// popping everything due before each push, then drains the line. Returns
/// every delivery in departure order.
pub fn run(line: &mut DelayLine<u64>, count: u64, spacing: Time, size_bytes: usize) -> Vec<Delivery<u64>> {
    let mut out = Vec::new();
    for i in 0..count {
        let now = Time::from_nanos(spacing.as_nanos() * i as i64);
        while let Some(d) = line.pop_next(now) {
            out.push(d);
        }
        line.push(now, size_bytes, i);
    }
    while let Some(t) = line.next_ready_time() {
        while let Some(d) = line.pop_next(t) {
            out.push(d);
        }
    }
    out
}

/// Builds a line and runs `count` packets 1 ms apart.
pub fn run_config(config: &LinkConfig, seed: u64, count: u64) -> Vec<Delivery<u64>> {
    let mut line = DelayLine::new(config, seed).expect("valid config");
    run(&mut line, count, Time::from_millis(1), 100)
}

/// Delay of each delivery, in seconds, indexed by push index (first copy).
pub fn delays_by_index(deliveries: &[Delivery<u64>], count: u64) -> Vec<Option<f64>> {
    let mut delays = vec![None; count as usize];
    for d in deliveries {
        let slot = &mut delays[d.packet as usize];
        if slot.is_none() {
            *slot = Some((d.deliver_at - d.pushed_at).as_secs_f64());
        }
    }
    delays
}

/// Kolmogorov-Smirnov statistic of `samples` against a CDF given by its
/// right-continuous value `cdf` and left limit `cdf_left` (they differ only
/// at atoms).
pub fn ks_statistic(samples: &[f64], cdf: impl Fn(f64) -> f64, cdf_left: impl Fn(f64) -> f64) -> f64 {
    let mut sorted = samples.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len() as f64;
    let mut d: f64 = 0.0;
    let mut i = 0;
    while i < sorted.len() {
        let x = sorted[i];
        let mut j = i;
        while j < sorted.len() && sorted[j] == x {
            j += 1;
        }
        // Empirical CDF just below x is i/n, at x it is j/n.
        d = d.max((cdf(x) - j as f64 / n).abs());
        d = d.max((cdf_left(x) - i as f64 / n).abs());
        i = j;
    }
    d
}

/// KS critical value at significance 0.001 for `n` samples: 1.95 / sqrt(n).
pub fn ks_bound(n: usize) -> f64 {
    1.95 / (n as f64).sqrt()
}

pub fn mean_std(samples: &[f64]) -> (f64, f64) {
    let n = samples.len() as f64;
    let mean = samples.iter().sum::<f64>() / n;
    let var = samples.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

/// Pearson correlation of successive samples.
pub fn lag1_correlation(samples: &[f64]) -> f64 {
    let (mean, std) = mean_std(samples);
    let n = samples.len();
    let cov = samples.windows(2).map(|w| (w[0] - mean) * (w[1] - mean)).sum::<f64>() / (n - 1) as f64;
    cov / (std * std)
}
