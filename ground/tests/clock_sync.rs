//! Clock sync against a simulated vehicle clock with offset and drift.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Exp, Normal};
use teleop_ground::clock_sync::{ClockSync, ClockSyncConfig};
use teleop_protocol::{Pong, Time, SEQ_MAX_STEP};

const OFFSET_S: f64 = 3.2;
const DRIFT: f64 = 50e-6;

fn vehicle_clock(t_ground_s: f64) -> f64 {
    OFFSET_S + t_ground_s * (1.0 + DRIFT)
}

/// Pings every second for `duration_s`; each direction has a base delay and
/// exponential jitter. Returns the estimator and the worst |offset error|
/// (vehicle_from_ground against the true vehicle clock) after `settle_s`.
fn run(forward: (f64, f64), backward: (f64, f64), duration_s: f64, settle_s: f64) -> (ClockSync, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let jf = Exp::new(1.0 / forward.1).expect("positive mean");
    let jb = Exp::new(1.0 / backward.1).expect("positive mean");
    let mut sync = ClockSync::new(&ClockSyncConfig::default());
    let mut worst: f64 = 0.0;
    let mut seq = 0;
    let mut t = 0.5;
    while t < duration_s {
        seq += 1;
        let t1 = t;
        let arrive = t1 + forward.0 + jf.sample(&mut rng);
        let t2 = vehicle_clock(arrive);
        let t3 = t2 + 0.0002; // vehicle turnaround
        let back_at = arrive + 0.0002 + backward.0 + jb.sample(&mut rng);
        let pong = Pong {
            seq,
            sent_ground: Time::from_secs_f64(t1),
            received_vehicle: Time::from_secs_f64(t2),
            sent_vehicle: Time::from_secs_f64(t3),
        };
        assert!(sync.on_pong(Time::from_secs_f64(back_at), &pong));
        if back_at > settle_s {
            for probe in [back_at, back_at + 0.5] {
                let est = sync.vehicle_from_ground(Time::from_secs_f64(probe)).as_secs_f64();
                worst = worst.max((est - vehicle_clock(probe)).abs());
            }
        }
        t += 1.0;
    }
    (sync, worst)
}

#[test]
fn symmetric_jittery_links_give_sub_millisecond_offsets() {
    // 30 ms each way plus exponential jitter with asymmetric means (2 ms
    // forward, 4 ms backward).
    let (_, early) = run((0.030, 0.002), (0.030, 0.004), 300.0, 30.0);
    let (sync, settled) = run((0.030, 0.002), (0.030, 0.004), 300.0, 130.0);
    println!(
        "symmetric base: worst offset error 30-300 s {:.3} ms, 130-300 s {:.3} ms, drift {:.2} ppm",
        early * 1e3,
        settled * 1e3,
        sync.drift() * 1e6
    );
    // Bounds: the min-RTT sample of a 10-ping window keeps ~1 ms of jitter,
    // half of it in the offset; once the 12-window (120 s) drift fit is full
    // the estimate stays within 1 ms; while it fills, the slope from 3-11
    // noisy points adds extrapolation error: 2 ms.
    assert!(settled < 1e-3, "settled {settled}");
    assert!(early < 2e-3, "early {early}");
    // Drift from the full fit: within 10 ppm of the true 50 ppm.
    assert!((sync.drift() - DRIFT).abs() < 10e-6, "drift {}", sync.drift());
    assert!(sync.is_synced());
}

#[test]
fn asymmetric_base_delay_error_is_bounded_by_half_the_asymmetry() {
    // 20 ms forward, 45 ms backward: NTP cannot see the 25 ms asymmetry, so
    // the offset is biased by half of it, 12.5 ms; the settled estimate is
    // within 1 ms of that bias (as in the symmetric case).
    let (_, worst) = run((0.020, 0.002), (0.045, 0.004), 300.0, 130.0);
    println!("asymmetric base: worst offset error 130-300 s {:.3} ms", worst * 1e3);
    assert!((worst - 0.0125).abs() < 1e-3, "worst {worst}");
}

#[test]
fn conversions_invert_and_bad_pongs_are_refused() {
    let (mut sync, _) = run((0.030, 0.005), (0.030, 0.005), 60.0, 0.0);
    for t in [1.0, 100.0, 1e4] {
        let g = Time::from_secs_f64(t);
        let back = sync.ground_from_vehicle(sync.vehicle_from_ground(g));
        // One fixed-point pass: exact to drift^2 times the 3.2 s offset,
        // below 50 ns for an estimated drift up to 120 ppm (the 60 s fit of
        // noisy windows reads the true 50 ppm as about 60).
        assert!((back - g).abs() <= Time::from_nanos(50), "{t}: {back:?}");
    }
    let accepted = sync.accepted();
    let stale =
        Pong { seq: 1, sent_ground: Time::ZERO, received_vehicle: Time::ZERO, sent_vehicle: Time::ZERO };
    assert!(!sync.on_pong(Time::from_secs_f64(70.0), &stale), "old seq");
    let backwards = Pong {
        seq: 10_000,
        sent_ground: Time::from_secs_f64(80.0),
        received_vehicle: Time::from_secs_f64(90.0),
        sent_vehicle: Time::from_secs_f64(89.0),
    };
    assert!(!sync.on_pong(Time::from_secs_f64(80.1), &backwards), "vehicle sent before it received");
    assert_eq!(sync.accepted(), accepted);
    assert_eq!(sync.rejected(), 2);
}

#[test]
fn absurd_sequences_and_stamps_are_refused_and_later_pongs_still_used() {
    let secs = Time::from_secs_f64;
    let pong = |seq: u64, t1: Time, t2: Time, t3: Time| Pong {
        seq,
        sent_ground: t1,
        received_vehicle: t2,
        sent_vehicle: t3,
    };
    let mut sync = ClockSync::new(&ClockSyncConfig::default());
    // The first of a stream must be a plausible count too.
    assert!(!sync.on_pong(secs(1.1), &pong(u64::MAX, secs(1.0), secs(1.05), secs(1.05))));
    assert!(sync.on_pong(secs(1.1), &pong(1, secs(1.0), secs(1.05), secs(1.05))));
    assert!(!sync.on_pong(secs(2.1), &pong(u64::MAX, secs(2.0), secs(2.05), secs(2.05))), "u64::MAX");
    assert!(!sync.on_pong(secs(2.1), &pong(2 + SEQ_MAX_STEP, secs(2.0), secs(2.05), secs(2.05))));
    // Stamps whose differences leave the i64 range: refused, not saturated
    // into a short round trip (MIN to MAX held "for 0 ns" after saturation).
    let (min, max) = (Time::MIN, Time::MAX);
    assert!(!sync.on_pong(secs(3.1), &pong(3, min, min, max)));
    assert!(!sync.on_pong(secs(3.1), &pong(3, min, secs(3.05), secs(3.05))));
    assert!(!sync.on_pong(secs(3.1), &pong(3, secs(3.0), min, max)));
    assert!(!sync.on_pong(secs(3.1), &pong(3, max, secs(3.05), secs(3.05))));
    assert_eq!((sync.accepted(), sync.rejected()), (1, 7));
    // The stream goes on with the next ping's answer.
    assert!(sync.on_pong(secs(4.1), &pong(4, secs(4.0), secs(4.05), secs(4.05))));
    assert_eq!(sync.accepted(), 2);
    assert!((sync.offset_at(secs(4.0))).abs() <= Time::from_nanos(1));
}

/// Pings every `interval_s` for `duration_s` through symmetric normal
/// jitter (base 0.25 s, deviation `sigma_s`, each way), with the window's
/// `low_rtt_fraction`; the worst |offset error| after `settle_s`.
fn run_normal(interval_s: f64, sigma_s: f64, low_rtt_fraction: f64, duration_s: f64, settle_s: f64) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let jitter = Normal::new(0.0, sigma_s).expect("positive deviation");
    let config = ClockSyncConfig { low_rtt_fraction, ..Default::default() };
    let mut sync = ClockSync::new(&config);
    let (mut worst, mut seq, mut t) = (0.0f64, 0, 0.5);
    while t < duration_s {
        seq += 1;
        let arrive = t + (0.25 + jitter.sample(&mut rng)).max(0.0);
        let back_at = arrive + (0.25 + jitter.sample(&mut rng)).max(0.0);
        let pong = Pong {
            seq,
            sent_ground: Time::from_secs_f64(t),
            received_vehicle: Time::from_secs_f64(vehicle_clock(arrive)),
            sent_vehicle: Time::from_secs_f64(vehicle_clock(arrive)),
        };
        assert!(sync.on_pong(Time::from_secs_f64(back_at), &pong));
        if back_at > settle_s {
            let est = sync.vehicle_from_ground(Time::from_secs_f64(back_at)).as_secs_f64();
            worst = worst.max((est - vehicle_clock(back_at)).abs());
        }
        t += interval_s;
    }
    worst
}

#[test]
fn averaging_the_fastest_exchanges_removes_symmetric_jitter_that_one_exchange_keeps() {
    // 30 ms normal jitter each way, pings at 10 Hz for 60 s, scored from
    // 5 s on. The fastest exchange alone (fraction 0, NTP's filter) keeps an
    // asymmetry of sigma / sqrt 2 = 21 ms in expectation whatever it is
    // chosen from (sum and difference of iid normals are independent):
    // measured 32.5 ms worst here. The mean of each window's fastest
    // quarter (the default): 8.3 ms worst, from the first seconds' few
    // exchanges. Bounds: under 12 ms, and over 20 ms for the fastest alone.
    let averaged = run_normal(0.1, 0.03, ClockSyncConfig::default().low_rtt_fraction, 60.0, 5.0);
    let fastest_only = run_normal(0.1, 0.03, 0.0, 60.0, 5.0);
    println!(
        "worst offset error: averaged {:.2} ms, fastest only {:.2} ms",
        averaged * 1e3,
        fastest_only * 1e3
    );
    assert!(averaged < 0.012, "averaged {averaged}");
    assert!(fastest_only > 0.020, "fastest only {fastest_only}");
}
