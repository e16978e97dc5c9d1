//! What a ground should expect of a link before it has measured it: the
//! delay by which a stream of packets, each also carried by the packets
//! after it (a command repeats the ones before it), reaches the far end.
//! Overtaking lets a late packet's content arrive inside a later one; on a
//! FIFO link a slow packet holds back every packet behind it, so delays
//! come in runs near the jitter's upper tail and nothing arrives early.

use crate::config::{ConfigError, LinkConfig, LossConfig};
use crate::delay_line::DelayLine;
use teleop_protocol::Time;

/// Packets simulated by [`availability_delay_s`].
pub const PRIOR_SAMPLES: usize = 20_000;

/// The delay within which `quantile` of the packets of a stream sent every
/// `period_s` are available at the far end, each packet also carried by the
/// `repeats` packets after it, on `link` with its losses, duplicates,
/// outages and rate limit left out (the delay, jitter, correlation,
/// reordering and ordering kept), over [`PRIOR_SAMPLES`] packets drawn from
/// `seed`. A pure function of its arguments (no clock, no I/O beyond an
/// empirical table's file). Errors: `link`'s own (an invalid field or an
/// unreadable table); `period_s` not positive; `quantile` outside (0, 1).
pub fn availability_delay_s(
    link: &LinkConfig,
    period_s: f64,
    repeats: usize,
    quantile: f64,
    seed: u64,
) -> Result<f64, ConfigError> {
    if !(period_s.is_finite() && period_s > 0.0) {
        return Err(ConfigError::invalid("period_s", format!("must be positive, got {period_s}")));
    }
    if !(quantile > 0.0 && quantile < 1.0) {
        return Err(ConfigError::invalid("quantile", format!("must be within (0, 1), got {quantile}")));
    }
    let lossless = LinkConfig {
        loss: LossConfig::default(),
        duplicate: 0.0,
        outages: Vec::new(),
        rate_bytes_per_s: 0.0,
        ..link.clone()
    };
    let mut line: DelayLine<usize> = DelayLine::new(&lossless, seed)?;
    let period = Time::from_secs_f64(period_s);
    let sent = |k: usize| Time::from_nanos(period.as_nanos().saturating_mul(k as i64));
    for k in 0..PRIOR_SAMPLES {
        line.push(sent(k), 0, k);
    }
    let mut arrival = vec![Time::MAX; PRIOR_SAMPLES];
    while let Some(d) = line.pop_next(Time::MAX) {
        arrival[d.packet] = arrival[d.packet].min(d.deliver_at);
    }
    // Packet k's content is there once it or one of the `repeats` after it is.
    let mut available_s: Vec<f64> = (0..PRIOR_SAMPLES.saturating_sub(repeats))
        .map(|k| {
            let first = arrival[k..=k + repeats].iter().copied().min().unwrap_or(Time::MAX);
            (first - sent(k)).as_secs_f64()
        })
        .collect();
    if available_s.is_empty() {
        return Ok(lossless.delay_s);
    }
    available_s.sort_by(f64::total_cmp);
    let index = ((available_s.len() - 1) as f64 * quantile).round() as usize;
    Ok(available_s[index.min(available_s.len() - 1)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Ordering;
    use crate::distribution::Distribution;

    fn link(jitter_s: f64, distribution: Distribution, ordering: Ordering) -> LinkConfig {
        LinkConfig { delay_s: 0.5, jitter_s, distribution, ordering, ..LinkConfig::default() }
    }

    #[test]
    fn a_constant_delay_is_its_own_prior() {
        for ordering in [Ordering::Overtake, Ordering::Fifo] {
            let d = availability_delay_s(&link(0.0, Distribution::Normal, ordering), 1e-3, 12, 0.995, 1);
            assert_eq!(d.unwrap(), 0.5);
        }
    }

    #[test]
    fn fifo_puts_the_prior_near_the_jitters_upper_tail_and_repeats_cut_overtaking_links() {
        // 20 ms normal jitter at 1 kHz. FIFO: each packet waits for the
        // slowest before it, so the p99.5 is well past one standard
        // deviation (0.561 s when written). Overtaking with 12 repeats: the
        // earliest of 13 copies, below the base delay plus one jitter
        // (0.497 s when written).
        let fifo =
            availability_delay_s(&link(0.02, Distribution::Normal, Ordering::Fifo), 1e-3, 12, 0.995, 1)
                .unwrap();
        assert!(fifo > 0.5 + 3.0 * 0.02, "{fifo}");
        let overtake =
            availability_delay_s(&link(0.02, Distribution::Normal, Ordering::Overtake), 1e-3, 12, 0.995, 1)
                .unwrap();
        assert!(overtake < 0.5 + 0.02, "{overtake}");
        // Without repeats an overtaking link's prior is the jitter's own
        // p99.5: 2.58 standard deviations (within the sampling error of
        // 20,000 draws, about 1.5 ms here; 0.5512 s when written).
        let bare =
            availability_delay_s(&link(0.02, Distribution::Normal, Ordering::Overtake), 1e-3, 0, 0.995, 1)
                .unwrap();
        assert!((bare - (0.5 + 2.576 * 0.02)).abs() < 3e-3, "{bare}");
    }

    #[test]
    fn bad_arguments_are_refused_by_name() {
        let ok = link(0.02, Distribution::Normal, Ordering::Fifo);
        let e = availability_delay_s(&ok, 0.0, 12, 0.995, 1).unwrap_err();
        assert!(e.to_string().contains("period_s"), "{e}");
        let e = availability_delay_s(&ok, 1e-3, 12, 1.0, 1).unwrap_err();
        assert!(e.to_string().contains("quantile"), "{e}");
        let bad = LinkConfig { jitter_s: -1.0, ..ok };
        assert!(availability_delay_s(&bad, 1e-3, 12, 0.995, 1).is_err());
    }
}
