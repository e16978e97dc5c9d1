//! Loss, duplication, reordering, ordering policy, rate limit, outages,
//! determinism and statistics of the delay line.

mod common;

use common::*;
use teleop_netsim::{DelayLine, Distribution, LinkConfig, LossConfig, LossModel, NetsimConfig, Ordering};
use teleop_protocol::{StatsSource, Time};

/// Delivered push indices in push order (first copies only).
fn delivered_mask(config: &LinkConfig, seed: u64, count: u64) -> (Vec<bool>, DelayLine<u64>) {
    let mut line = DelayLine::new(config, seed).unwrap();
    let out = run(&mut line, count, Time::from_millis(1), 100);
    let mut mask = vec![false; count as usize];
    for d in &out {
        mask[d.packet as usize] = true;
    }
    (mask, line)
}

/// Lengths of the runs of consecutive lost packets.
fn loss_bursts(mask: &[bool]) -> Vec<usize> {
    let mut bursts = Vec::new();
    let mut run_len = 0;
    for delivered in mask {
        if *delivered {
            if run_len > 0 {
                bursts.push(run_len);
            }
            run_len = 0;
        } else {
            run_len += 1;
        }
    }
    if run_len > 0 {
        bursts.push(run_len);
    }
    bursts
}

fn loss(model: LossModel, p: f64, r: Option<f64>, one_minus_h: f64, one_minus_k: f64) -> LinkConfig {
    LinkConfig {
        delay_s: 0.02,
        loss: LossConfig { model, p, r, one_minus_h, one_minus_k },
        ..LinkConfig::default()
    }
}

#[test]
fn bernoulli_loss_rate() {
    let n = 100_000;
    let (mask, line) = delivered_mask(&loss(LossModel::Bernoulli, 0.1, None, 1.0, 0.0), 11, n);
    let lost = mask.iter().filter(|d| !**d).count() as f64;
    // Binomial standard error sqrt(0.09/N) = 0.00095; allow 0.004.
    assert!((lost / n as f64 - 0.1).abs() < 0.004, "rate {}", lost / n as f64);
    assert_eq!(line.stats().lost as f64, lost);
    // Independent losses: mean burst 1/(1-p) = 1.111 (std error ~0.004).
    let bursts = loss_bursts(&mask);
    let mean = bursts.iter().sum::<usize>() as f64 / bursts.len() as f64;
    assert!((mean - 1.0 / 0.9).abs() < 0.02, "mean burst {mean}");
}

#[test]
fn gilbert_loss_matches_closed_forms() {
    // Simple Gilbert (1-k = 0, 1-h = 1): loss rate p/(p+r) = 1/6, bursts are
    // Bad sojourns, geometric with mean 1/r = 4.
    let (p, r) = (0.05, 0.25);
    let n = 200_000;
    let config = loss(LossModel::GilbertElliott, p, Some(r), 1.0, 0.0);
    let (mask, line) = delivered_mask(&config, 12, n);
    let rate = mask.iter().filter(|d| !**d).count() as f64 / n as f64;
    let expected = p / (p + r);
    assert!((config.loss.stationary_loss_rate() - expected).abs() < 1e-15);
    // Markov-chain standard error: sqrt(pi(1-pi)/N * (1+l)/(1-l)) with
    // l = 1-p-r = 0.7: 0.002; allow 0.008.
    assert!((rate - expected).abs() < 0.008, "rate {rate} vs {expected}");
    let bursts = loss_bursts(&mask);
    let mean = bursts.iter().sum::<usize>() as f64 / bursts.len() as f64;
    // ~8300 bursts, geometric std sqrt(1-r)/r = 3.46: standard error 0.038;
    // allow 0.15.
    assert!((mean - 1.0 / r).abs() < 0.15, "mean burst {mean}");
    assert_eq!(line.stats().lost, mask.iter().filter(|d| !**d).count() as u64);
}

#[test]
fn gilbert_elliott_general_loss_rate() {
    // Losses in both states: rate (r (1-k) + p (1-h)) / (p + r)
    // = (0.2 * 0.01 + 0.02 * 0.6) / 0.22 = 0.063636.
    let config = loss(LossModel::GilbertElliott, 0.02, Some(0.2), 0.6, 0.01);
    let n = 200_000;
    let (mask, _) = delivered_mask(&config, 13, n);
    let rate = mask.iter().filter(|d| !**d).count() as f64 / n as f64;
    let expected = (0.2 * 0.01 + 0.02 * 0.6) / 0.22;
    assert!((config.loss.stationary_loss_rate() - expected).abs() < 1e-12);
    // Bad sojourns average 5 packets, so losses cluster: the standard error
    // is ~0.0015 (state-chain variance inflation (1+l)/(1-l) = 8.1 on the
    // Bad fraction); allow 0.006.
    assert!((rate - expected).abs() < 0.006, "rate {rate} vs {expected}");
}

#[test]
fn gilbert_r_defaults_to_one_minus_p() {
    // netem: `gemodel p` alone means r = 1 - p, 1-h = 1, 1-k = 0, so the
    // loss rate is p/(p + 1 - p) = p.
    let config = loss(LossModel::GilbertElliott, 0.1, None, 1.0, 0.0);
    let n = 100_000;
    let (mask, _) = delivered_mask(&config, 14, n);
    let rate = mask.iter().filter(|d| !**d).count() as f64 / n as f64;
    // Binomial-like standard error 0.001; allow 0.004.
    assert!((rate - 0.1).abs() < 0.004, "rate {rate}");
}

#[test]
fn duplication_rate() {
    let config = LinkConfig { delay_s: 0.01, jitter_s: 0.002, duplicate: 0.2, ..LinkConfig::default() };
    let n = 100_000u64;
    let mut line = DelayLine::new(&config, 15).unwrap();
    let out = run(&mut line, n, Time::from_millis(1), 100);
    let mut copies = vec![0u32; n as usize];
    for d in &out {
        copies[d.packet as usize] += 1;
    }
    assert!(copies.iter().all(|c| *c == 1 || *c == 2));
    let twice = copies.iter().filter(|c| **c == 2).count() as u64;
    let stats = line.stats();
    assert_eq!(stats.duplicated, twice);
    assert_eq!(stats.packets_out, n + twice);
    // Binomial standard error sqrt(0.16/N) = 0.0013; allow 0.005.
    let rate = twice as f64 / n as f64;
    assert!((rate - 0.2).abs() < 0.005, "rate {rate}");
}

/// Fraction of packets sent immediately (zero delay) and their indices.
fn immediate(config: &LinkConfig, seed: u64, n: u64) -> Vec<bool> {
    let out = run_config(config, seed, n);
    delays_by_index(&out, n).into_iter().map(|d| d.unwrap() == 0.0).collect()
}

#[test]
fn reorder_probability_without_gap() {
    let config = LinkConfig { delay_s: 0.01, reorder: 0.25, ..LinkConfig::default() };
    let n = 100_000;
    let flags = immediate(&config, 16, n);
    let rate = flags.iter().filter(|f| **f).count() as f64 / n as f64;
    // Binomial standard error 0.0014; allow 0.006.
    assert!((rate - 0.25).abs() < 0.006, "rate {rate}");
}

#[test]
fn reorder_gap_follows_netem() {
    // gap 5: after a reordered packet the next 4 are delayed normally, then
    // each is reordered with probability 0.25: cycles of 4 + Geometric(0.25)
    // (mean 4) packets with one reordered each, so the rate is 1/8.
    let config = LinkConfig { delay_s: 0.01, reorder: 0.25, reorder_gap: 5, ..LinkConfig::default() };
    let n = 100_000;
    let flags = immediate(&config, 17, n);
    assert!(flags[..4].iter().all(|f| !*f), "the first gap-1 are delayed");
    let positions: Vec<usize> = (0..n as usize).filter(|i| flags[*i]).collect();
    assert!(positions.windows(2).all(|w| w[1] - w[0] >= 5), "two reordered packets closer than the gap");
    let rate = positions.len() as f64 / n as f64;
    // ~12 500 cycles, cycle-length std sqrt(0.75)/0.25 = 3.46 over mean 8:
    // rate standard error ~0.0006; allow 0.004.
    assert!((rate - 0.125).abs() < 0.004, "rate {rate}");
}

/// Counts deliveries that left after a packet pushed later (the stats'
/// definition), from the departure order.
fn count_reordered(out: &[teleop_netsim::Delivery<u64>]) -> u64 {
    let mut max_seen: Option<u64> = None;
    let mut reordered = 0;
    for d in out {
        match max_seen {
            Some(m) if d.packet < m => reordered += 1,
            Some(m) if d.packet == m => {}
            _ => max_seen = Some(d.packet),
        }
    }
    reordered
}

#[test]
fn overtake_reorders_when_jitter_exceeds_spacing_and_fifo_never_does() {
    // 5 ms uniform jitter with 1 ms spacing: packets overtake often.
    let base = LinkConfig {
        delay_s: 0.05,
        jitter_s: 0.005,
        distribution: Distribution::Uniform,
        ..LinkConfig::default()
    };
    let n = 20_000;
    let mut overtake = DelayLine::new(&base, 18).unwrap();
    let out = run(&mut overtake, n, Time::from_millis(1), 100);
    let measured = count_reordered(&out);
    assert_eq!(overtake.stats().reordered, measured);
    // Two neighbours with independent U(-5, 5) ms jitter swap when their
    // difference exceeds 1 ms: probability 0.405; so far more than 10 %
    // of packets must arrive out of order.
    assert!(measured > n / 10, "only {measured} reordered");

    let fifo_config = LinkConfig { ordering: Ordering::Fifo, ..base.clone() };
    let mut fifo = DelayLine::new(&fifo_config, 18).unwrap();
    let out = run(&mut fifo, n, Time::from_millis(1), 100);
    assert_eq!(out.len(), n as usize);
    assert!(out.windows(2).all(|w| w[0].packet < w[1].packet && w[0].deliver_at <= w[1].deliver_at));
    assert_eq!(fifo.stats().reordered, 0);
    // fifo never delivers earlier than overtake's own delay would allow.
    assert!(out.iter().all(|d| d.deliver_at - d.pushed_at >= Time::from_millis(45)));

    // Jitter below the spacing: overtake keeps the order too.
    let small = LinkConfig { jitter_s: 0.0004, ..base };
    let mut line = DelayLine::new(&small, 18).unwrap();
    run(&mut line, n, Time::from_millis(1), 100);
    assert_eq!(line.stats().reordered, 0);
}

#[test]
fn rate_limit_caps_throughput_and_counts_queue_drops() {
    // 100 kB/s, 972-byte payload + 28 bytes overhead = 1000 bytes: 10 ms per
    // packet, 100 packets/s. Offered: 200 packets/s for 10 s.
    let config = LinkConfig {
        delay_s: 0.02,
        rate_bytes_per_s: 100_000.0,
        overhead_bytes: 28,
        queue_limit_packets: 50,
        ..LinkConfig::default()
    };
    let mut line = DelayLine::new(&config, 19).unwrap();
    let n = 2000;
    let out = run(&mut line, n, Time::from_millis(5), 972);
    let stats = line.stats();
    assert_eq!(stats.packets_in, n);
    assert_eq!(stats.packets_out + stats.queue_drops, n);
    // Saturated transmitter: consecutive departures exactly 10 ms apart
    // (the serialisation time; integer nanoseconds, no rounding here).
    assert!(out.windows(2).all(|w| w[1].deliver_at - w[0].deliver_at == Time::from_millis(10)));
    // Throughput over the run: 10 s at 100 packets/s plus the 50 queued at
    // the end, give or take one packet in service.
    let served = stats.packets_out as i64;
    assert!((served - 1050).abs() <= 2, "served {served}");
    assert!((stats.queue_drops as i64 - 950).abs() <= 2, "drops {}", stats.queue_drops);

    // Below capacity (50 packets/s): nothing dropped, every packet takes the
    // 10 ms serialisation plus the 20 ms delay, exactly.
    let mut line = DelayLine::new(&config, 19).unwrap();
    let out = run(&mut line, 500, Time::from_millis(20), 972);
    assert_eq!(line.stats().queue_drops, 0);
    assert_eq!(out.len(), 500);
    assert!(out.iter().all(|d| d.deliver_at - d.pushed_at == Time::from_millis(30)));
}

#[test]
fn outages_drop_everything_inside_and_nothing_outside() {
    let config = LinkConfig {
        delay_s: 0.05,
        jitter_s: 0.01,
        distribution: Distribution::Normal,
        outages: vec![[1.0, 2.0], [3.0, 3.5]],
        ..LinkConfig::default()
    };
    let n = 5000; // 5 s at 1 kHz
    let (mask, line) = delivered_mask(&config, 20, n);
    let inside = |i: usize| {
        let t = i as f64 * 1e-3;
        (1.0..2.0).contains(&t) || (3.0..3.5).contains(&t)
    };
    for (i, delivered) in mask.iter().enumerate() {
        assert_eq!(*delivered, !inside(i), "packet {i} pushed at {} ms", i);
    }
    assert_eq!(line.stats().outage_drops, 1500);
    assert_eq!(line.stats().lost, 0);
}

#[test]
fn same_seed_same_output_different_seed_differs() {
    let config = LinkConfig {
        delay_s: 0.1,
        jitter_s: 0.01,
        distribution: Distribution::Pareto,
        correlation: 0.3,
        loss: LossConfig { model: LossModel::GilbertElliott, p: 0.02, r: Some(0.3), ..LossConfig::default() },
        duplicate: 0.05,
        reorder: 0.02,
        reorder_gap: 3,
        rate_bytes_per_s: 1e6,
        ..LinkConfig::default()
    };
    let a = run_config(&config, 42, 5000);
    let b = run_config(&config, 42, 5000);
    let c = run_config(&config, 43, 5000);
    assert_eq!(a, b);
    assert_ne!(a, c);
    // The two directions built from one run seed are independent streams.
    let both = NetsimConfig { forward: config.clone(), backward: config };
    let mut lines = both.build_lines::<u64, u64>(42).unwrap();
    let f = run(&mut lines.forward, 5000, Time::from_millis(1), 100);
    let g = run(&mut lines.backward, 5000, Time::from_millis(1), 100);
    assert_eq!(f, a);
    assert_ne!(f, g);
}

#[test]
fn impairments_use_separate_random_streams() {
    // Switching loss on must not change the delay draws of the survivors.
    let base = LinkConfig {
        delay_s: 0.1,
        jitter_s: 0.01,
        distribution: Distribution::Normal,
        ..LinkConfig::default()
    };
    let with_loss = LinkConfig {
        loss: LossConfig { model: LossModel::Bernoulli, p: 0.3, ..LossConfig::default() },
        ..base.clone()
    };
    let plain = delays_by_index(&run_config(&base, 3, 1000), 1000);
    let lossy = delays_by_index(&run_config(&with_loss, 3, 1000), 1000);
    // Loss removes packets, so delays are drawn for fewer of them; the
    // delay stream is still the same sequence, taken by the survivors.
    let survivors: Vec<f64> = lossy.iter().flatten().cloned().collect();
    let firsts: Vec<f64> = plain.iter().flatten().take(survivors.len()).cloned().collect();
    assert_eq!(survivors, firsts);
}

#[test]
fn stats_percentiles_and_wire_form() {
    let config = LinkConfig {
        delay_s: 0.1,
        jitter_s: 0.01,
        distribution: Distribution::Normal,
        loss: LossConfig { model: LossModel::Bernoulli, p: 0.05, ..LossConfig::default() },
        outages: vec![[10.0, 11.0]],
        ..LinkConfig::default()
    };
    let n = 20_000;
    let mut line = DelayLine::new(&config, 21).unwrap();
    let out = run(&mut line, n, Time::from_millis(1), 100);
    let mut delays: Vec<i64> = out.iter().map(|d| (d.deliver_at - d.pushed_at).as_nanos()).collect();
    delays.sort_unstable();
    let rank = |q: f64| delays[((q * delays.len() as f64).ceil() as usize).max(1) - 1];
    let stats = line.stats();
    for (got, q) in [(stats.delay_p50, 0.5), (stats.delay_p90, 0.9), (stats.delay_p99, 0.99)] {
        let exact = rank(q) as f64;
        // Histogram bucket midpoints are within 1/256 of the exact value.
        assert!((got.as_nanos() as f64 - exact).abs() <= exact / 256.0, "q {q}");
    }
    assert_eq!(stats.delay_max.as_nanos(), *delays.last().unwrap());
    assert_eq!(stats.packets_in, n);
    assert_eq!(stats.outage_drops, 1000);
    assert_eq!(stats.packets_in, stats.packets_out + stats.lost + stats.outage_drops);
    let wire = stats.to_wire(StatsSource::NetsimForward);
    assert_eq!(wire.source, StatsSource::NetsimForward);
    assert_eq!(wire.lost, stats.lost + stats.outage_drops);
    assert_eq!(wire.packets_out, stats.packets_out);
    assert_eq!(wire.delay_p99, stats.delay_p99);
}

#[test]
fn default_link_is_perfect_and_immediate() {
    let mut line: DelayLine<&str> = DelayLine::new(&LinkConfig::default(), 0).unwrap();
    assert_eq!(line.next_ready_time(), None);
    line.push(Time::from_millis(5), 10, "a");
    line.push(Time::from_millis(5), 10, "b");
    assert_eq!(line.next_ready_time(), Some(Time::from_millis(5)));
    assert!(line.pop_ready(Time::from_millis(4)).is_empty());
    assert_eq!(line.pop_ready(Time::from_millis(5)), vec!["a", "b"]);
    assert_eq!(line.in_flight(), 0);
    let stats = line.stats();
    assert_eq!((stats.packets_in, stats.packets_out, stats.lost), (2, 2, 0));
    assert_eq!(stats.delay_max, Time::ZERO);
}

#[test]
fn pop_ready_waits_for_the_delay() {
    let config = LinkConfig { delay_s: 0.1, ..LinkConfig::default() };
    let mut line = DelayLine::new(&config, 0).unwrap();
    line.push(Time::ZERO, 10, 1u8);
    line.push(Time::from_millis(10), 10, 2u8);
    assert!(line.pop_ready(Time::from_millis(99)).is_empty());
    assert_eq!(line.next_ready_time(), Some(Time::from_millis(100)));
    let mut out = Vec::new();
    line.pop_ready_into(Time::from_millis(100), &mut out);
    assert_eq!(out, vec![1]);
    line.pop_ready_into(Time::from_millis(200), &mut out);
    assert_eq!(out, vec![1, 2]);
}

/// `LinkStatsReport::in_flight` (what the live runtimes read off the relay)
/// is the line's own count of copies scheduled and not yet popped, at every
/// instant, with every impairment that creates or removes copies on.
#[test]
fn in_flight_from_the_statistics_is_the_lines_own_count() {
    let config = LinkConfig {
        delay_s: 0.05,
        jitter_s: 0.02,
        distribution: Distribution::ParetoNormal,
        loss: LossConfig { model: LossModel::GilbertElliott, p: 0.02, r: Some(0.3), ..LossConfig::default() },
        duplicate: 0.05,
        reorder: 0.02,
        rate_bytes_per_s: 200_000.0,
        queue_limit_packets: 20,
        outages: vec![[0.5, 0.7]],
        ..LinkConfig::default()
    };
    let mut line = DelayLine::<u64>::new(&config, 7).unwrap();
    let mut checked = 0;
    for i in 0..3000u64 {
        let now = Time::from_millis(i as i64 / 2);
        while line.pop_next(now).is_some() {}
        line.push(now, 500, i);
        assert_eq!(line.stats().in_flight(), line.in_flight() as u64, "packet {i}");
        checked += u64::from(line.in_flight() > 0);
    }
    assert!(checked > 2000, "the line was rarely busy ({checked} instants): the check proved little");
    let stats = line.stats();
    assert!(
        stats.queue_drops > 0 && stats.duplicated > 0 && stats.lost > 0 && stats.outage_drops > 0,
        "{stats:?}"
    );
}
