//! Delay distributions: Kolmogorov-Smirnov statistic of the delivered delays
//! against each configured distribution's CDF, moments, correlation.
//!
//! KS bounds: 1.95 / sqrt(n) is the 0.1 % critical value for i.i.d.
//! samples; the seed is fixed, so each test is deterministic, and a broken
//! shape (wrong scale, wrong offset, wrong formula) gives D of order 0.05 or
//! more at n = 50 000, far above the bound of 0.0087.

mod common;

use common::*;
use teleop_netsim::{standard_normal_cdf, DelayLine, Distribution, LinkConfig, PARETO_CAP};
use teleop_protocol::Time;

const N: u64 = 50_000;
const DELAY_S: f64 = 0.1;
const JITTER_S: f64 = 0.01;

fn jitter_config(distribution: Distribution) -> LinkConfig {
    LinkConfig { delay_s: DELAY_S, jitter_s: JITTER_S, distribution, ..LinkConfig::default() }
}

fn delays(config: &LinkConfig, seed: u64) -> Vec<f64> {
    let out = run_config(config, seed, N);
    assert_eq!(out.len(), N as usize, "nothing is lost on this link");
    delays_by_index(&out, N).into_iter().map(|d| d.unwrap()).collect()
}

#[test]
fn uniform_jitter_matches_uniform_cdf() {
    let samples = delays(&jitter_config(Distribution::Uniform), 1);
    let cdf = |x: f64| ((x - (DELAY_S - JITTER_S)) / (2.0 * JITTER_S)).clamp(0.0, 1.0);
    let d = ks_statistic(&samples, cdf, cdf);
    assert!(d < ks_bound(samples.len()), "KS D = {d}");
    let (mean, std) = mean_std(&samples);
    let expected_std = JITTER_S / 3f64.sqrt();
    // Standard error of the mean is std/sqrt(N) = 2.6e-5 s; allow 4 of them.
    assert!((mean - DELAY_S).abs() < 4.0 * expected_std / (N as f64).sqrt(), "mean {mean}");
    // Relative standard error of the std of a uniform is ~0.45/sqrt(N) = 0.2 %;
    // 1 % is 5 of them.
    assert!((std / expected_std - 1.0).abs() < 0.01, "std {std}");
    let (lo, hi) = samples.iter().fold((f64::MAX, f64::MIN), |(lo, hi), x| (lo.min(*x), hi.max(*x)));
    // Support [delay - jitter, delay + jitter], to the nanosecond.
    assert!(lo >= DELAY_S - JITTER_S - 1e-9 && hi <= DELAY_S + JITTER_S + 1e-9);
}

#[test]
fn normal_jitter_matches_normal_cdf() {
    let samples = delays(&jitter_config(Distribution::Normal), 2);
    let cdf = |x: f64| standard_normal_cdf((x - DELAY_S) / JITTER_S);
    let d = ks_statistic(&samples, cdf, cdf);
    assert!(d < ks_bound(samples.len()), "KS D = {d}");
    let (mean, std) = mean_std(&samples);
    // 4 standard errors of the mean (4.5e-5 s *4 ~ 1.8e-4 s).
    assert!((mean - DELAY_S).abs() < 4.0 * JITTER_S / (N as f64).sqrt(), "mean {mean}");
    // Relative standard error of a normal std is 1/sqrt(2N) = 0.32 %; 1.5 %.
    assert!((std / JITTER_S - 1.0).abs() < 0.015, "std {std}");
    // Sorted-sample quantiles: p50 and p90 of N(0.1, 0.01^2) are 0.1 and
    // 0.112816; quantile standard errors are ~6e-5 s, allow 3e-4 s.
    let mut sorted = samples.clone();
    sorted.sort_by(f64::total_cmp);
    let q = |p: f64| sorted[(p * sorted.len() as f64) as usize];
    assert!((q(0.5) - 0.1).abs() < 3e-4, "p50 {}", q(0.5));
    assert!((q(0.9) - 0.112_815_5).abs() < 3e-4, "p90 {}", q(0.9));
}

/// CDF of netem's pareto jitter in jitter units: `y = (4/3)(U^(-1/3) - 1.5)`
/// with `U` uniform, so `P(Y <= y) = 1 - (1.5 + 0.75 y)^(-3)` on
/// `[-2/3, PARETO_CAP)`, with an atom at the cap.
fn pareto_units_cdf_left(y: f64) -> f64 {
    if y <= -2.0 / 3.0 {
        0.0
    } else if y > PARETO_CAP {
        1.0
    } else {
        1.0 - (1.5 + 0.75 * y).powi(-3)
    }
}

#[test]
fn pareto_jitter_matches_netem_pareto_cdf() {
    let samples = delays(&jitter_config(Distribution::Pareto), 3);
    let to_units = |x: f64| (x - DELAY_S) / JITTER_S;
    // The cap is an atom; the delays are rounded to 1 ns = 1e-7 jitter units.
    let cap_units = PARETO_CAP - 1e-6;
    let cdf = |x: f64| {
        let y = to_units(x);
        if y >= cap_units {
            1.0
        } else {
            pareto_units_cdf_left(y)
        }
    };
    let cdf_left = |x: f64| pareto_units_cdf_left(to_units(x).min(cap_units));
    let d = ks_statistic(&samples, cdf, cdf_left);
    assert!(d < ks_bound(samples.len()), "KS D = {d}");
    // The atom at the cap holds (1.5 + 0.75 cap)^-3 = 1.0974 % of the
    // samples; binomial standard error 0.047 %, allow 0.2 %.
    let at_cap = samples.iter().filter(|x| to_units(**x) >= cap_units).count() as f64 / N as f64;
    let expected = (1.5 + 0.75 * PARETO_CAP).powi(-3);
    assert!((at_cap - expected).abs() < 0.002, "at cap {at_cap} vs {expected}");
    // Minimum: delay - (2/3) jitter.
    let lo = samples.iter().cloned().fold(f64::MAX, f64::min);
    assert!(lo >= DELAY_S - 2.0 / 3.0 * JITTER_S - 1e-9, "min {lo}");
}

#[test]
fn pareto_normal_jitter_matches_netem_table_cdf() {
    let samples = delays(&jitter_config(Distribution::ParetoNormal), 4);
    // netem's paretonormal value at quantile q = Phi(z) is
    // (z + 3 P(q)) / 4, increasing in z: invert by bisection on z.
    let value = |z: f64| {
        let tail = standard_normal_cdf(-z);
        let pareto = if tail <= 0.0 {
            PARETO_CAP
        } else {
            ((tail.powf(-1.0 / 3.0) - 1.5) * 4.0 / 3.0).min(PARETO_CAP)
        };
        (z + 3.0 * pareto) / 4.0
    };
    let cdf = |x: f64| {
        let y = (x - DELAY_S) / JITTER_S;
        let (mut lo, mut hi) = (-12.0, 12.0);
        for _ in 0..80 {
            let mid = 0.5 * (lo + hi);
            if value(mid) <= y {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        standard_normal_cdf(lo)
    };
    let d = ks_statistic(&samples, cdf, cdf);
    assert!(d < ks_bound(samples.len()), "KS D = {d}");
}

#[test]
fn empirical_table_reproduces_its_own_cdf() {
    // A skewed table of 400 measured-looking delays (40..160 ms).
    let values: Vec<f64> = (0..400)
        .map(|i| {
            let u = ((i as f64 * 0.618_033_988_75) % 1.0 + 0.001).min(0.999);
            0.04 + 0.12 * u * u
        })
        .collect();
    let text: String = std::iter::once("# measured delays, seconds\n".to_string())
        .chain(values.iter().map(|v| format!("{v:.9}\n")))
        .collect();
    let path = std::env::temp_dir().join(format!("teleop_netsim_table_{}.txt", std::process::id()));
    std::fs::write(&path, text).unwrap();
    let config = LinkConfig {
        distribution: Distribution::Empirical,
        table_path: Some(path.clone()),
        ..LinkConfig::default()
    };
    let table = config.load_table().unwrap();
    let out = run_config(&config, 5, N);
    std::fs::remove_file(&path).ok();
    let samples: Vec<i64> = out.iter().map(|d| (d.deliver_at - d.pushed_at).as_nanos()).collect();
    // Both CDFs are step functions jumping only at table values, so the KS
    // supremum is attained at those values.
    let mut sorted = samples.clone();
    sorted.sort_unstable();
    let mut d: f64 = 0.0;
    for v in table.sorted_delays_s() {
        let v_ns = Time::from_secs_f64(*v).as_nanos();
        let below = sorted.partition_point(|x| *x <= v_ns) as f64 / sorted.len() as f64;
        d = d.max((below - table.cdf(*v)).abs());
    }
    assert!(d < ks_bound(sorted.len()), "KS D = {d}");
    // Every delivered delay is a table entry.
    let entries: Vec<i64> =
        table.sorted_delays_s().iter().map(|v| Time::from_secs_f64(*v).as_nanos()).collect();
    assert!(samples.iter().all(|s| entries.binary_search(s).is_ok()));
}

#[test]
fn empirical_delay_adds_base_delay_to_the_table() {
    let table = "0.010\n0.020\n".parse().unwrap();
    let config = LinkConfig { delay_s: 0.05, distribution: Distribution::Empirical, ..LinkConfig::default() };
    let mut line = DelayLine::with_table(&config, Some(table), 9).unwrap();
    let out = run(&mut line, 1000, Time::from_millis(1), 10);
    let mut seen = [0usize; 2];
    for d in &out {
        match (d.deliver_at - d.pushed_at).as_nanos() {
            60_000_000 => seen[0] += 1,
            70_000_000 => seen[1] += 1,
            other => panic!("delay {other} ns is not 50 ms + a table entry"),
        }
    }
    // Each of the two entries is drawn with probability 1/2: 1000 draws,
    // binomial std 16, so both counts lie well within 400..600.
    assert!(seen.iter().all(|c| (400..600).contains(c)), "{seen:?}");
}

#[test]
fn normal_correlation_gives_the_stated_lag1_correlation() {
    let rho = 0.7;
    let config = LinkConfig { correlation: rho, ..jitter_config(Distribution::Normal) };
    let samples = delays(&config, 6);
    let r1 = lag1_correlation(&samples);
    // Standard error of a lag-1 sample correlation of AR(1) is about
    // sqrt((1 - rho^2)/N) = 0.0032; allow 0.015.
    assert!((r1 - rho).abs() < 0.015, "lag-1 {r1}");
    // The marginal stays normal. Correlated samples inflate the empirical
    // CDF's variance by at most (1 + rho)/(1 - rho) = 5.7, so the KS bound
    // grows by sqrt(5.7) = 2.4.
    let cdf = |x: f64| standard_normal_cdf((x - DELAY_S) / JITTER_S);
    let d = ks_statistic(&samples, cdf, cdf);
    let inflation = ((1.0 + rho) / (1.0 - rho)).sqrt();
    assert!(d < inflation * ks_bound(samples.len()), "KS D = {d}");
}

#[test]
fn uniform_correlation_follows_the_gaussian_copula() {
    let rho = 0.7;
    let config = LinkConfig { correlation: rho, ..jitter_config(Distribution::Uniform) };
    let samples = delays(&config, 7);
    let r1 = lag1_correlation(&samples);
    // Pearson = Spearman for uniform marginals: (6/pi) asin(rho/2) = 0.6829.
    let expected = 6.0 / std::f64::consts::PI * (rho / 2.0).asin();
    assert!((r1 - expected).abs() < 0.015, "lag-1 {r1} vs {expected}");
    let cdf = |x: f64| ((x - (DELAY_S - JITTER_S)) / (2.0 * JITTER_S)).clamp(0.0, 1.0);
    let d = ks_statistic(&samples, cdf, cdf);
    let inflation = ((1.0 + rho) / (1.0 - rho)).sqrt();
    assert!(d < inflation * ks_bound(samples.len()), "KS D = {d}");
    // Without correlation the lag-1 correlation vanishes (|r| < 4/sqrt(N)).
    let independent = delays(&jitter_config(Distribution::Uniform), 7);
    assert!(lag1_correlation(&independent).abs() < 4.0 / (N as f64).sqrt());
}

#[test]
fn constant_delay_is_exact() {
    let config = LinkConfig { delay_s: 0.123, ..LinkConfig::default() };
    let out = run_config(&config, 8, 100);
    assert_eq!(out.len(), 100);
    for (i, d) in out.iter().enumerate() {
        assert_eq!(d.packet, i as u64);
        assert_eq!(d.deliver_at - d.pushed_at, Time::from_millis(123));
    }
}
