//! Predictor unit tests: history interpolation, yaw wrap, model replay.

mod ch5_support;

use ch5_support::{model, thesis_ch5};
use nalgebra::Vector3;
use teleop_ground::predictors::{
    Acting, Ch5Predictor, Ch5PredictorConfig, Ch5State, NoPredictor, Predictor, ReplayPredictor,
    ReplayPredictorConfig,
};
use teleop_model::dynamics::{step_rigid_body, ExternalWrench};
use teleop_model::frames::{rotation_about, wrap_angle_rad, GRAVITY_M_S2};
use teleop_model::{IdleHold, RigidBodyState, Wrench};
use teleop_protocol::Time;

fn ms(v: i64) -> Time {
    Time::from_millis(v)
}

#[test]
fn ch5_history_interpolates_between_substeps() {
    let nominal = thesis_ch5();
    // Started from the measurement itself (not carried ahead), so the
    // estimate is the free fall from the origin at t = 0.
    let config = Ch5PredictorConfig { propagate_start: false, ..Default::default() };
    let mut p = Ch5Predictor::new(&config, &nominal, 0.1, 0.1);
    // Level, moving at 1 m/s along x, in free fall (no thrust): x is linear
    // and z quadratic in time, and no measurement corrects them.
    let start = RigidBodyState { velocity_m_s: Vector3::new(1.0, 0.0, 0.0), ..Default::default() };
    p.on_measurement(ms(0), ms(0), &start);
    p.on_command(ms(0), ms(100), &Wrench::default());
    p.predict(ms(50), ms(150));
    for t_us in [10_500_i64, 20_250, 33_333, 49_999] {
        let t = Time::from_micros(t_us);
        let z = p.estimate_at(t).expect("initialised").0;
        let ts = t.as_secs_f64();
        // Linear in time: interpolation is exact to rounding (1e-12).
        assert!((z[6] - ts).abs() < 1e-12, "x at {ts}: {}", z[6]);
        // Quadratic: linear interpolation over 1 ms substeps is off by at
        // most g h^2 / 8 = 1.23e-6 m (plus rounding).
        let bound = GRAVITY_M_S2 * 1e-6 / 8.0 + 1e-12;
        assert!((z[10] + 0.5 * GRAVITY_M_S2 * ts * ts).abs() <= bound, "z at {ts}: {}", z[10]);
    }
    // A point off the substep grid does differ from both neighbours.
    let mid = p.estimate_at(Time::from_micros(10_500)).expect("initialised").0[6];
    let lo = p.estimate_at(ms(10)).expect("initialised").0[6];
    assert!((mid - lo - 0.0005).abs() < 1e-12);
}

#[test]
fn ch5_starts_from_the_first_measurement_carried_ahead_by_the_model() {
    // Sampled 0.1 s before it arrives, estimating 0.1 s after: the estimate
    // starts 0.2 s along the model. Tilted 0.4 rad in roll at rest with hover
    // thrust (the input in force before any command) it accelerates along
    // `R e3 g - g e3` (sideways and down, 0.2 s: about 0.08 m and 0.02 m).
    // Checked against the plant's own RK4 over the same 0.2 s (1e-9 m: both
    // are 4th order at 1 ms steps on a constant-rate motion).
    let nominal = thesis_ch5();
    let mut p = Ch5Predictor::new(&Ch5PredictorConfig::default(), &nominal, 0.1, 0.1);
    let start = RigidBodyState {
        world_from_body: rotation_about(&Vector3::x(), 0.4),
        position_m: Vector3::new(0.0, 0.0, 2.0),
        ..Default::default()
    };
    p.on_measurement(ms(100), ms(0), &start);
    let predicted = p.predict(ms(100), ms(200)).expect("initialised");
    let hover = Wrench { thrust_n: nominal.mass_kg * GRAVITY_M_S2, torque_body_nm: Vector3::zeros() };
    let mut truth = start;
    for _ in 0..200 {
        truth = step_rigid_body(&model(), &truth, &hover, &ExternalWrench::default(), 1e-3);
    }
    assert!(
        (predicted.position_m - truth.position_m).norm() < 1e-9,
        "{} vs {}",
        predicted.position_m,
        truth.position_m
    );
    assert!((predicted.position_m - start.position_m).norm() > 0.05, "it moved: {}", predicted.position_m);
    // As the thesis does it (`propagate_start = false`): the measurement itself.
    let config = Ch5PredictorConfig { propagate_start: false, ..Default::default() };
    let mut thesis = Ch5Predictor::new(&config, &nominal, 0.1, 0.1);
    thesis.on_measurement(ms(100), ms(0), &start);
    let as_measured = thesis.predict(ms(100), ms(200)).expect("initialised");
    assert!((as_measured.position_m - start.position_m).norm() < 1e-12);
}

#[test]
fn ch5_yaw_estimate_crosses_plus_minus_pi_without_a_jump() {
    let nominal = thesis_ch5();
    let (tau_f, tau_b) = (0.1, 0.1);
    let mut p = Ch5Predictor::new(&Ch5PredictorConfig::default(), &nominal, tau_f, tau_b);
    // A level vehicle spinning at 0.3 rad/s, hover thrust, no torque: the
    // chapter-5 model is exact for it. Yaw crosses pi at about 12.1 s.
    let (psi0, rate) = (-0.5, 0.3);
    let truth = |t: f64| RigidBodyState {
        world_from_body: rotation_about(&Vector3::z(), psi0 + rate * t),
        omega_body_rad_s: Vector3::new(0.0, 0.0, rate),
        position_m: Vector3::new(0.0, 0.0, 1.0),
        ..Default::default()
    };
    let hover = Wrench { thrust_n: nominal.mass_kg * GRAVITY_M_S2, ..Default::default() };
    let mut crossed = false;
    let mut worst_late: f64 = 0.0;
    for i in 0..=4000_i64 {
        let now = ms(5 * i); // 200 Hz samples, each arriving tau_b late
        let sample = now - Time::from_secs_f64(tau_b);
        if sample >= Time::ZERO {
            p.on_measurement(now, sample, &truth(sample.as_secs_f64()));
        }
        if let Some(est) = p.predict(now, now + Time::from_secs_f64(tau_f)) {
            p.on_command(now, now + Time::from_secs_f64(tau_f), &hover);
            let (t_now, z) = p.current().expect("initialised");
            assert_eq!(t_now, now);
            let true_psi = psi0 + rate * (now.as_secs_f64() + tau_f);
            let err = wrap_angle_rad(z.0[4] - true_psi);
            // The same through the RigidBodyState conversion.
            let est_psi = est.world_from_body[(1, 0)].atan2(est.world_from_body[(0, 0)]);
            let err_rb = wrap_angle_rad(est_psi - true_psi);
            if now.as_secs_f64() >= 10.0 {
                worst_late = worst_late.max(err.abs()).max(err_rb.abs());
                crossed |= wrap_angle_rad(true_psi) < 0.0;
            }
        }
    }
    assert!(crossed, "the truth must cross +-pi inside the checked window");
    // Started 0.06 rad off (tau rate), the error decays at rate ~ k; from
    // 10 s on it must be below 1e-3 rad, and a wrap bug would show 2 pi.
    println!("worst yaw error from 10 s: {worst_late:.3e} rad");
    assert!(worst_late < 1e-3, "yaw error {worst_late}");
}

#[test]
fn ch5_state_conversion_round_trips() {
    let s = RigidBodyState {
        position_m: Vector3::new(1.0, -2.0, 3.0),
        velocity_m_s: Vector3::new(0.1, 0.2, -0.3),
        world_from_body: rotation_about(&Vector3::new(0.3, -0.5, 1.0), 0.7),
        omega_body_rad_s: Vector3::new(0.4, -0.2, 0.9),
    };
    let back = Ch5State::from_rigid_body(&s).to_rigid_body();
    // Exact transforms, so only rounding (1e-12).
    assert!((back.world_from_body - s.world_from_body).norm() < 1e-12);
    assert!((back.omega_body_rad_s - s.omega_body_rad_s).norm() < 1e-12);
    assert!((back.position_m - s.position_m).norm() < 1e-15);
    assert!((back.velocity_m_s - s.velocity_m_s).norm() < 1e-15);
}

#[test]
fn replay_is_exact_when_the_model_is_exact() {
    for reuse in [false, true] {
        replay_is_exact_when_the_model_is_exact_with(reuse);
    }
}

fn replay_is_exact_when_the_model_is_exact_with(reuse: bool) {
    let nominal = thesis_ch5();
    let plant = model();
    let tau_f = ms(100);
    let tau_b = ms(80);
    let hover = Wrench { thrust_n: nominal.mass_kg * GRAVITY_M_S2, ..Default::default() };
    let config = ReplayPredictorConfig { reuse, ..Default::default() };
    let mut p = ReplayPredictor::new(&config, &nominal, IdleHold::HoverWrench);
    let mut state = RigidBodyState { position_m: Vector3::new(0.0, 0.0, 1.0), ..Default::default() };
    let mut acting = hover; // what the replay assumes before the first command
    let mut sent: Vec<(Time, Wrench)> = Vec::new();
    let mut predictions: Vec<(Time, RigidBodyState)> = Vec::new();
    let mut step_counts: Vec<u32> = Vec::new();
    let mut history = vec![state];
    for i in 0..3000_i64 {
        let now = ms(i);
        // Measurements every 5 ms, delivered tau_b late.
        if i % 5 == 0 && now >= tau_b {
            let sample = now - tau_b;
            p.on_measurement(now, sample, &history[(sample.as_nanos() / 1_000_000) as usize]);
        }
        // Commands every 2 ms: varying thrust and torques.
        if i % 2 == 0 && i >= 100 {
            let apply = now + tau_f;
            let pred = p.predict(now, apply).expect("has a measurement");
            predictions.push((apply, pred));
            step_counts.push(p.last_step_count());
            let ts = now.as_secs_f64();
            let w = Wrench {
                thrust_n: nominal.mass_kg * GRAVITY_M_S2 * (1.0 + 0.1 * (3.0 * ts).sin()),
                torque_body_nm: Vector3::new(1e-3 * (2.0 * ts).sin(), -1e-3 * ts.cos(), 5e-4),
            };
            p.on_command(now, apply, &w);
            sent.push((apply, w));
        }
        // The plant applies each command from its apply time.
        if let Some((_, w)) = sent.iter().find(|(a, _)| *a == now) {
            acting = *w;
        }
        state = step_rigid_body(&plant, &state, &acting, &ExternalWrench::default(), 1e-3);
        history.push(state);
    }
    let mut worst: f64 = 0.0;
    let mut checked = 0;
    for (apply, pred) in &predictions {
        if let Some(t) = history.get((apply.as_nanos() / 1_000_000) as usize) {
            worst = worst.max((pred.position_m - t.position_m).norm());
            worst = worst.max((pred.world_from_body - t.world_from_body).norm());
            worst = worst.max((pred.omega_body_rad_s - t.omega_body_rad_s).norm());
            checked += 1;
        }
    }
    let (max_steps, min_steps) = (step_counts.iter().max(), step_counts.iter().min());
    println!(
        "replay (reuse {reuse}): {checked} predictions, worst error {worst:.3e}, steps {min_steps:?}..{max_steps:?}, {:?}",
        p.reuse_counts()
    );
    assert!(checked > 1000);
    // Same steps, same model: equal up to rounding; 1e-10 leaves room for
    // the summation order over thousands of steps (and for the resumed
    // replays, which split the same steps differently, and the reuse's
    // change of frame).
    assert!(worst < 1e-10, "worst replay error {worst}");
    if reuse {
        // One anchor (the first prediction), reused from then on: a tick
        // integrates the measurement to its join, the anchor over the new
        // command and the last segment, 1 ms steps: at most 8 RK4 steps.
        assert_eq!(p.reuse_counts().new_anchors, 1);
        assert_eq!(p.reuse_counts().full, 0);
        assert!(min_steps.is_some_and(|n| *n <= 8), "{min_steps:?}");
    } else {
        // A full replay covers the 180-184 ms horizon at 1 ms steps; a tick
        // with no new measurement resumes the previous replay: one 2 ms tick.
        assert!(max_steps.is_some_and(|n| (180..=185).contains(n)), "{max_steps:?}");
        assert_eq!(min_steps, Some(&2));
    }
}

#[test]
fn replay_bounds_its_cost_with_coarser_steps() {
    let nominal = thesis_ch5();
    // The full replay (the reuse integrates at `step_s` over commands; here
    // there are none, so the whole horizon is one segment).
    let config = ReplayPredictorConfig { step_s: 0.001, max_steps: 200, reuse: false, ..Default::default() };
    let mut p = ReplayPredictor::new(&config, &nominal, IdleHold::HoverWrench);
    p.on_measurement(ms(0), ms(0), &RigidBodyState::default());
    p.predict(ms(0), ms(2000));
    // 2 s at 1 ms would be 2000 steps; the cap holds it to 200.
    assert!(p.last_step_count() <= 200, "{}", p.last_step_count());
    assert!(p.last_step_count() >= 190);
}

#[test]
fn no_predictor_returns_the_newest_measurement() {
    let mut p = NoPredictor::new();
    assert!(p.predict(ms(0), ms(100)).is_none());
    let a = RigidBodyState { position_m: Vector3::new(1.0, 0.0, 0.0), ..Default::default() };
    let b = RigidBodyState { position_m: Vector3::new(2.0, 0.0, 0.0), ..Default::default() };
    p.on_measurement(ms(10), ms(5), &a);
    p.on_measurement(ms(11), ms(3), &b); // older sample: ignored
    assert_eq!(p.predict(ms(12), ms(112)).expect("has one").position_m.x, 1.0);
}

#[test]
fn replay_follows_what_the_vehicle_reports_acting_not_what_was_planned() {
    let nominal = thesis_ch5();
    let hover = Wrench { thrust_n: nominal.mass_kg * GRAVITY_M_S2, ..Wrench::default() };
    // The residual observer off: the measurements below (at rest after a
    // reported free fall) are made up, and it would read a force into them.
    let config = ReplayPredictorConfig { disturbance_rate_per_s: 0.0, ..Default::default() };
    let mut p = ReplayPredictor::new(&config, &nominal, IdleHold::HoverWrench);
    // Planned: hover from 0 ms, and hover again from 50 ms.
    p.on_command(ms(0), ms(0), &hover);
    p.on_command(ms(0), ms(50), &hover);
    p.on_measurement(ms(10), ms(0), &RigidBodyState::default());
    let planned = p.predict(ms(10), ms(50)).expect("measured").position_m.z;
    assert!(planned.abs() < 1e-9, "hovering as planned: z = {planned}");
    // The vehicle says nothing of the ground's acted at 0 ms (its command
    // was lost: the motors were off, say): free fall until the next one.
    p.on_acting(ms(0), &Acting::Wrench(Wrench::default()));
    let fell = p.predict(ms(10), ms(50)).expect("measured").position_m.z;
    // -g t^2 / 2 at 50 ms; RK4 on a constant acceleration is exact to rounding.
    assert!((fell + 0.5 * GRAVITY_M_S2 * 0.05f64.powi(2)).abs() < 1e-9, "z = {fell}");
    // From 50 ms the planned hover acts again: the speed reached is kept.
    let later = p.predict(ms(10), ms(100)).expect("measured");
    assert!((later.velocity_m_s.z + GRAVITY_M_S2 * 0.05).abs() < 1e-9, "{:?}", later.velocity_m_s);
    // A newer measurement forgets the old report.
    p.on_measurement(ms(20), ms(10), &RigidBodyState::default());
    assert!(p.predict(ms(20), ms(50)).expect("measured").position_m.z.abs() < 1e-9);
}

#[test]
fn ch5_follows_a_longer_playout_delay_at_once_and_a_clock_shift_exactly() {
    let nominal = thesis_ch5();
    let mut p = Ch5Predictor::new(&Ch5PredictorConfig::default(), &nominal, 0.1, 0.1);
    let hover = Wrench { thrust_n: nominal.mass_kg * GRAVITY_M_S2, ..Wrench::default() };
    // Level, hovering, moving at 1 m/s along x: x is linear in time.
    let start = RigidBodyState { velocity_m_s: Vector3::new(1.0, 0.0, 0.0), ..Default::default() };
    p.on_measurement(ms(0), ms(0), &start);
    p.on_command(ms(0), ms(100), &hover);
    let before = p.predict(ms(50), ms(150)).expect("initialised").position_m.x;
    // 40 ms more playout: the estimate now stands for 40 ms later.
    p.on_delays(ms(140), ms(100));
    let after = p.predict(ms(50), ms(190)).expect("initialised").position_m.x;
    // 1 m/s over 40 ms; RK4 on a linear motion is exact to rounding.
    assert!((after - before - 0.040).abs() < 1e-9, "moved {} m", after - before);
    // A clock shift moves the instants the history stands for, not its values.
    let target = ms(150);
    let at_target = p.estimate_for(target).expect("history").0;
    p.on_clock_shift(ms(7));
    let shifted = p.estimate_for(target + ms(7)).expect("history").0;
    assert_eq!(at_target, shifted);
}

/// The vehicle's idle law at 1 kHz, held over each step as its motor loop
/// holds it, from `start`, with an `extra` torque the model lacks; states
/// every ms.
fn fly_idle(
    idle: IdleHold,
    start: RigidBodyState,
    extra_torque_nm: Vector3<f64>,
    ms_total: usize,
) -> Vec<RigidBodyState> {
    let nominal = thesis_ch5();
    let inertia = Vector3::from(nominal.inertia_diag_kg_m2);
    let disturbance = ExternalWrench { torque_body_nm: extra_torque_nm, ..Default::default() };
    let mut s = start;
    let mut out = vec![s];
    for _ in 0..ms_total {
        let w = idle.wrench(nominal.mass_kg, &inertia, &s);
        s = step_rigid_body(&model(), &s, &w, &disturbance, 1e-3);
        out.push(s);
    }
    out
}

fn tilted() -> RigidBodyState {
    RigidBodyState {
        position_m: Vector3::new(0.0, 0.0, 2.0),
        world_from_body: rotation_about(&Vector3::new(1.0, 0.5, 0.0).normalize(), 0.3),
        omega_body_rad_s: Vector3::new(0.5, -0.2, 0.1),
        ..Default::default()
    }
}

#[test]
fn replay_flies_the_vehicles_level_hold_before_the_first_command() {
    let nominal = thesis_ch5();
    let truth = fly_idle(IdleHold::HoldLevel, tilted(), Vector3::zeros(), 300);
    let config =
        ReplayPredictorConfig { disturbance_rate_per_s: 0.0, idle_learning_s: 0.0, ..Default::default() };
    let predicted = |idle| {
        let mut p = ReplayPredictor::new(&config, &nominal, idle);
        p.on_measurement(ms(50), ms(0), &tilted());
        p.on_acting(ms(0), &Acting::Idle);
        p.predict(ms(50), ms(300)).expect("a measurement, and nothing to learn first")
    };
    let held = predicted(IdleHold::HoldLevel);
    // The same law on the same 1 ms grid: equal up to rounding (1e-9).
    assert!((held.world_from_body - truth[300].world_from_body).norm() < 1e-9);
    assert!((held.position_m - truth[300].position_m).norm() < 1e-9);
    // Near level by then (0.3 s is about 5 time constants of the hold).
    assert!(held.world_from_body[(2, 2)] > (0.02f64).cos(), "{:?}", held.world_from_body);
    // The failure this replaces: assuming the open-loop hover wrench
    // keeps the 0.3 rad tilt and its rates, far from the held attitude.
    let open_loop = predicted(IdleHold::HoverWrench);
    assert!((open_loop.world_from_body - truth[300].world_from_body).norm() > 0.2);
}

#[test]
fn a_level_holding_vehicles_first_prediction_waits_for_the_idle_residuals() {
    let nominal = thesis_ch5();
    // A torque the model lacks (a CG offset's, say), steady while held.
    let extra = Vector3::new(0.02, -0.01, 0.0);
    let truth = fly_idle(IdleHold::HoldLevel, RigidBodyState::default(), extra, 1000);
    let config =
        ReplayPredictorConfig { idle_learning_s: 0.5, disturbance_rate_per_s: 10.0, ..Default::default() };
    let mut p = ReplayPredictor::new(&config, &nominal, IdleHold::HoldLevel);
    let mut first_prediction = None;
    // Measurements every ms, 100 ms late; the ground asks for a prediction each ms.
    for i in 100..1000usize {
        p.on_measurement(ms(i as i64), ms(i as i64 - 100), &truth[i - 100]);
        p.on_acting(ms(i as i64 - 100), &Acting::Idle);
        if p.predict(ms(i as i64), ms(i as i64 + 100)).is_some() && first_prediction.is_none() {
            first_prediction = Some(i);
        }
    }
    // 0.5 s of residuals: the first is sample 1 ms's (against sample 0),
    // the 500th sample 500 ms's, arrived at 600 ms.
    assert_eq!(first_prediction, Some(600));
    // What it learnt: the missing torque, within 10 % (1 - e^-5 of it
    // followed, the rest is the hold's own response).
    let learnt = p.disturbance_estimate().torque_body_nm;
    assert!((learnt - extra).norm() < 0.1 * extra.norm(), "learnt {learnt:?} of {extra:?}");

    // No waiting for a vehicle that does not hold itself, nor for one that
    // is not idle (a ground taking over a flying vehicle).
    let mut open_loop = ReplayPredictor::new(&config, &nominal, IdleHold::HoverWrench);
    open_loop.on_measurement(ms(100), ms(0), &truth[0]);
    open_loop.on_acting(ms(0), &Acting::Idle);
    assert!(open_loop.predict(ms(100), ms(200)).is_some());
    let mut flying = ReplayPredictor::new(&config, &nominal, IdleHold::HoldLevel);
    flying.on_measurement(ms(100), ms(0), &truth[0]);
    flying.on_acting(
        ms(0),
        &Acting::Wrench(Wrench { thrust_n: nominal.mass_kg * GRAVITY_M_S2, ..Default::default() }),
    );
    assert!(flying.predict(ms(100), ms(200)).is_some());
    // Nor with the observer off (rate 0): it would wait forever, and the
    // vehicle would never be commanded (found flying ch3-ndob-I so).
    let off = ReplayPredictorConfig { disturbance_rate_per_s: 0.0, ..config };
    let mut blind = ReplayPredictor::new(&off, &nominal, IdleHold::HoldLevel);
    blind.on_measurement(ms(100), ms(0), &truth[0]);
    blind.on_acting(ms(0), &Acting::Idle);
    assert!(blind.predict(ms(100), ms(200)).is_some());
}

/// Issue 15, item 2: the replay reused across ticks agrees with a fresh
/// 1 ms fixed-step RK4 replay of the same horizon at every tick, within
/// 1 mm (the bound; asserted at 0.1 mm), through 1 s each way
/// with up to 40 ms of jitter on the measurements (so some arrive out of
/// order and are dropped), with the residual observer learning a force and
/// torque disturbance, and with and without noise on the measured body
/// rate (the part of the state the reuse integrates as a deviation).
/// Backstepping closes the loop on the reused prediction, so the commands
/// are a flight's, chattering on the noise, not a pattern.
#[test]
fn a_reused_replay_agrees_with_a_fresh_one_within_a_millimetre() {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    use teleop_ground::controllers::backstepping::{BacksteppingConfig, BacksteppingController};
    use teleop_ground::controllers::{Controller, ReferenceSample};

    let nominal = thesis_ch5();
    let plant = model();
    let (tau_f, tau_b) = (ms(1000), ms(1000));
    let disturbance = ExternalWrench {
        force_world_n: Vector3::new(0.05, -0.03, 0.02),
        torque_body_nm: Vector3::new(2e-4, -1e-4, 5e-5),
    };
    for omega_noise_rad_s in [0.0f64, 5e-4] {
        let mut fast =
            ReplayPredictor::new(&ReplayPredictorConfig::default(), &nominal, IdleHold::HoverWrench);
        let reference_config =
            ReplayPredictorConfig { reuse: false, step_s: 0.001, max_steps: u32::MAX, ..Default::default() };
        let mut reference = ReplayPredictor::new(&reference_config, &nominal, IdleHold::HoverWrench);
        let mut controller = BacksteppingController::new(&BacksteppingConfig::default(), &nominal);
        let target = ReferenceSample::hover(Vector3::new(0.0, 0.0, 1.0), 0.0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(15);
        let noise = Normal::new(0.0, omega_noise_rad_s.max(1e-300)).expect("finite");
        let hover = Wrench { thrust_n: nominal.mass_kg * GRAVITY_M_S2, ..Default::default() };
        let mut state = RigidBodyState { position_m: Vector3::new(0.0, 0.0, 1.0), ..Default::default() };
        let mut acting = hover;
        let mut sent: std::collections::VecDeque<(Time, Wrench)> = Default::default();
        // (arrival, sample time, state), by arrival.
        let mut in_flight: Vec<(Time, Time, RigidBodyState)> = Vec::new();
        let jitter = rand_distr::Uniform::new(0, 40_000_000_i64).expect("non-empty");
        let (mut out_of_order, mut newest) = (0, Time::ZERO);
        let (mut worst_position_m, mut worst_attitude, mut worst_velocity_m_s) = (0.0f64, 0.0f64, 0.0f64);
        let mut compared = 0;
        for i in 0..8000_i64 {
            let now = ms(i);
            // Sampled every 5 ms, delivered tau_b late.
            if i % 5 == 0 {
                let mut m = state;
                if omega_noise_rad_s > 0.0 {
                    m.omega_body_rad_s += Vector3::from_fn(|_, _| noise.sample(&mut rng));
                }
                let late = Time::from_nanos(jitter.sample(&mut rng));
                in_flight.push((now + tau_b + late, now, m));
                in_flight.sort_by_key(|(arrival, _, _)| *arrival);
            }
            while in_flight.first().is_some_and(|(arrival, _, _)| *arrival <= now) {
                let (_, t, m) = in_flight.remove(0);
                if t < newest {
                    out_of_order += 1;
                }
                newest = newest.max(t);
                for p in [&mut fast, &mut reference] {
                    p.on_measurement(now, t, &m);
                    p.on_acting(t, &Acting::Wrench(acting_at(&sent, t, hover)));
                }
            }
            if i % 2 == 0 && i >= 1100 {
                let apply = now + tau_f;
                let (Some(a), Some(b)) = (fast.predict(now, apply), reference.predict(now, apply)) else {
                    panic!("no prediction at {i} ms")
                };
                worst_position_m = worst_position_m.max((a.position_m - b.position_m).norm());
                worst_velocity_m_s = worst_velocity_m_s.max((a.velocity_m_s - b.velocity_m_s).norm());
                worst_attitude = worst_attitude.max((a.world_from_body - b.world_from_body).norm());
                compared += 1;
                let w = controller.command(apply, &a, &target);
                fast.on_command(now, apply, &w);
                reference.on_command(now, apply, &w);
                sent.push_back((apply, w));
            }
            if let Some((_, w)) = sent.iter().rev().find(|(a, _)| *a <= now) {
                acting = *w;
            }
            state = step_rigid_body(&plant, &state, &acting, &disturbance, 1e-3);
        }
        let counts = fast.reuse_counts();
        println!(
            "omega noise {omega_noise_rad_s}: {compared} ticks, worst position {worst_position_m:.3e} m, \
             velocity {worst_velocity_m_s:.3e} m/s, attitude {worst_attitude:.3e}; {counts:?}; \
             {out_of_order} out of order; final {:?}",
            state.position_m
        );
        assert!(compared >= 3000);
        assert!(state.position_m.iter().all(|v| v.is_finite()) && (state.position_m.z - 1.0).abs() < 1.0);
        // A tenth of the bound, at every tick (measured: under
        // 1e-6 m without noise, 2e-5 m with it).
        assert!(worst_position_m < 1e-4, "worst position difference {worst_position_m} m");
        assert!(worst_velocity_m_s < 1e-4, "worst velocity difference {worst_velocity_m_s} m/s");
        assert!(worst_attitude < 1e-4, "worst attitude difference {worst_attitude}");
        // Reused on nearly every tick (what makes it cheap).
        let total = counts.reused + counts.new_anchors;
        assert_eq!(counts.full, 0, "{counts:?}");
        assert!(counts.reused as f64 >= 0.99 * total as f64, "{counts:?}");
        // The anchor grew old (2 s) and a successor took over.
        assert!(counts.handed_over >= 1, "{counts:?}");
        assert!(out_of_order > 0, "the jitter reordered nothing");
    }
}

/// What the plant applied at `t`: the latest command applied by then.
fn acting_at(sent: &std::collections::VecDeque<(Time, Wrench)>, t: Time, before: Wrench) -> Wrench {
    sent.iter().rev().find(|(a, _)| *a <= t).map_or(before, |(_, w)| *w)
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig { cases: 24, ..Default::default() })]

    /// The reused replay against the full one through whatever a link and
    /// a station do to the call sequence: command gaps of 1 to 4 ms, a
    /// command now and then that replaces the ones after its apply time (a
    /// shrinking playout delay), measurements every 1 to 9 ms delivered
    /// with 0 to 60 ms of jitter (reordered, the older ones ignored), noisy
    /// body rates, reports of a late command (the vehicle still flying the
    /// previous one), clock-mapping shifts. Never a panic, the same answer
    /// (`None` or a state), and within 1e-4 m (a tenth of issue 15's 1 mm).
    #[test]
    fn the_reused_replay_follows_the_full_one_through_any_call_sequence(
        seed in 0u64..1_000_000,
        delay_ms in 20i64..400,
        noise_rad_s in 0.0f64..2e-3,
    ) {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let nominal = thesis_ch5();
        let plant = model();
        let tau = ms(delay_ms);
        let mut fast = ReplayPredictor::new(&ReplayPredictorConfig::default(), &nominal, IdleHold::HoverWrench);
        let full_config =
            ReplayPredictorConfig { reuse: false, step_s: 0.001, max_steps: u32::MAX, ..Default::default() };
        let mut full = ReplayPredictor::new(&full_config, &nominal, IdleHold::HoverWrench);
        let hover = Wrench { thrust_n: nominal.mass_kg * GRAVITY_M_S2, ..Default::default() };
        let disturbance = ExternalWrench {
            force_world_n: Vector3::new(rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05), 0.0),
            torque_body_nm: Vector3::new(rng.random_range(-1e-4..1e-4), rng.random_range(-1e-4..1e-4), 0.0),
        };
        let mut state = RigidBodyState { position_m: Vector3::new(0.0, 0.0, 1.0), ..Default::default() };
        let mut sent: std::collections::VecDeque<(Time, Wrench)> = Default::default();
        let mut in_flight: Vec<(Time, Time, RigidBodyState)> = Vec::new();
        let (mut next_sample, mut next_command) = (ms(0), ms(0));
        let mut worst: f64 = 0.0;
        let mut compared = 0;
        let mut shift_total = Time::ZERO;
        for i in 0..1500_i64 {
            let now = ms(i);
            if now >= next_sample {
                let mut m = state;
                m.omega_body_rad_s += Vector3::from_fn(|_, _| rng.random_range(-noise_rad_s..=noise_rad_s));
                let late = ms(rng.random_range(0..=60));
                in_flight.push((now + tau + late, now, m));
                in_flight.sort_by_key(|(arrival, _, _)| *arrival);
                next_sample = now + ms(rng.random_range(1..=9));
            }
            while in_flight.first().is_some_and(|(arrival, _, _)| *arrival <= now) {
                let (_, t, m) = in_flight.remove(0);
                // The station's clock mapping may have moved since.
                let t_ground = t + shift_total;
                let acting_now = sent.iter().rev().find(|(a, _)| *a <= t).map_or(hover, |(_, w)| *w);
                // One report in ten: a command that came late, the vehicle
                // still on the one before.
                let reported = if rng.random_range(0..10) == 0 {
                    sent.iter().rev().filter(|(a, _)| *a <= t).nth(1).map_or(hover, |(_, w)| *w)
                } else {
                    acting_now
                };
                for p in [&mut fast, &mut full] {
                    p.on_measurement(now + shift_total, t_ground, &m);
                    p.on_acting(t_ground, &Acting::Wrench(reported));
                }
            }
            if rng.random_range(0..500) == 0 {
                let delta = Time::from_micros(rng.random_range(-500..=500));
                shift_total += delta;
                for p in [&mut fast, &mut full] {
                    p.on_clock_shift(delta);
                }
            }
            if now >= next_command && i >= 100 {
                // Apply times on the plant's clock; a shrinking playout now
                // and then replaces the commands after the new apply time.
                let back = if rng.random_range(0..50) == 0 { ms(rng.random_range(1..=6)) } else { Time::ZERO };
                let apply = now + tau - back;
                let now_ground = now + shift_total;
                let (a, b) = (fast.predict(now_ground, apply + shift_total), full.predict(now_ground, apply + shift_total));
                proptest::prop_assert_eq!(a.is_some(), b.is_some(), "tick {}", i);
                if let (Some(a), Some(b)) = (a, b) {
                    worst = worst.max((a.position_m - b.position_m).norm());
                    compared += 1;
                }
                let ts = now.as_secs_f64();
                let w = Wrench {
                    thrust_n: hover.thrust_n * (1.0 + 0.05 * (5.0 * ts).sin() + rng.random_range(-0.02..0.02)),
                    torque_body_nm: Vector3::new(
                        1e-4 * (3.0 * ts).sin() + rng.random_range(-2e-4..2e-4),
                        -1e-4 * (2.0 * ts).cos() + rng.random_range(-2e-4..2e-4),
                        rng.random_range(-1e-4..1e-4),
                    ),
                };
                for p in [&mut fast, &mut full] {
                    p.on_command(now_ground, apply + shift_total, &w);
                }
                while sent.back().is_some_and(|(a, _)| *a >= apply) {
                    sent.pop_back();
                }
                sent.push_back((apply, w));
                next_command = now + ms(rng.random_range(1..=4));
            }
            let acting = sent.iter().rev().find(|(a, _)| *a <= now).map_or(hover, |(_, w)| *w);
            state = step_rigid_body(&plant, &state, &acting, &disturbance, 1e-3);
        }
        proptest::prop_assert!(compared > 100, "{} compared", compared);
        proptest::prop_assert!(worst < 1e-4, "worst {} m, {:?}", worst, fast.reuse_counts());
    }
}

/// Issue 18: a CG off the rotors' centre torques the body in proportion to
/// the thrust (`-f r_G x e3`). With `torque_per_thrust` the residual
/// observer learns that lever and keeps predicting right when the thrust
/// moves; the constant-torque observer is right only at the thrust it
/// learnt at. Thrust steps between 0.8 and 1.2 times hover every 0.5 s,
/// 50 ms each way; errors compared over the last 2 s of 4.
#[test]
fn a_torque_per_thrust_observer_follows_a_cg_lever_through_thrust_steps() {
    let nominal = thesis_ch5();
    let plant = model();
    let hover = Wrench { thrust_n: nominal.mass_kg * GRAVITY_M_S2, ..Default::default() };
    let lever_nm_per_n = Vector3::new(-2e-4, 1.5e-4, 0.0); // -r_G x e3 with r_G = (0.15, 0.2, 0) mm
    let tau = ms(50);
    let mut worst_by_model = Vec::new();
    for torque_per_thrust in [false, true] {
        let config =
            ReplayPredictorConfig { disturbance_rate_per_s: 10.0, torque_per_thrust, ..Default::default() };
        let mut p = ReplayPredictor::new(&config, &nominal, IdleHold::HoverWrench);
        let mut state = RigidBodyState { position_m: Vector3::new(0.0, 0.0, 1.0), ..Default::default() };
        let mut sent: Vec<(Time, Wrench)> = Vec::new();
        let mut history = vec![state];
        let mut predictions: Vec<(Time, RigidBodyState)> = Vec::new();
        for i in 0..4000_i64 {
            let now = ms(i);
            let acting = sent.iter().rev().find(|(a, _)| *a <= now).map_or(hover, |(_, w)| *w);
            if i % 5 == 0 && now >= tau {
                let sample = now - tau;
                let at = sent.iter().rev().find(|(a, _)| *a <= sample).map_or(hover, |(_, w)| *w);
                p.on_measurement(now, sample, &history[(sample.as_nanos() / 1_000_000) as usize]);
                p.on_acting(sample, &Acting::Wrench(at));
            }
            if i % 2 == 0 && i >= 60 {
                let apply = now + tau;
                if let Some(pred) = p.predict(now, apply) {
                    predictions.push((apply, pred));
                }
                let high = (now.as_nanos() / 500_000_000) % 2 == 0;
                let w =
                    Wrench { thrust_n: hover.thrust_n * if high { 1.2 } else { 0.8 }, ..Wrench::default() };
                p.on_command(now, apply, &w);
                sent.push((apply, w));
            }
            let external =
                ExternalWrench { torque_body_nm: lever_nm_per_n * acting.thrust_n, ..Default::default() };
            state = step_rigid_body(&plant, &state, &acting, &external, 1e-3);
            history.push(state);
        }
        let worst = predictions
            .iter()
            .filter(|(t, _)| *t >= ms(2000))
            .filter_map(|(t, pred)| history.get((t.as_nanos() / 1_000_000) as usize).map(|s| (pred, s)))
            .map(|(pred, s)| (pred.omega_body_rad_s - s.omega_body_rad_s).norm())
            .fold(0.0, f64::max);
        println!("torque_per_thrust {torque_per_thrust}: worst body-rate error {worst:.3e} rad/s");
        if torque_per_thrust {
            // The lever learnt: the torque at hover thrust within 5 %.
            let learnt = p.disturbance_estimate().torque_body_nm;
            let truth = lever_nm_per_n * hover.thrust_n;
            assert!((learnt - truth).norm() < 0.05 * truth.norm(), "{learnt:?} against {truth:?}");
        }
        worst_by_model.push(worst);
    }
    // A constant torque is wrong by 20 % of the lever's torque after each
    // step until it relearns it; the lever is right through them.
    assert!(worst_by_model[1] < 0.2 * worst_by_model[0], "{worst_by_model:?}");
}

#[test]
fn a_trend_observer_follows_a_ramping_disturbance_through_the_horizon() {
    let nominal = thesis_ch5();
    let plant = model();
    let hover = Wrench { thrust_n: nominal.mass_kg * GRAVITY_M_S2, ..Default::default() };
    // A disturbance ramping from 0.5 s on, as the thesis's chapter-3 atan
    // ramp does near its start.
    let force_rate_n_s = Vector3::new(0.05, -0.03, 0.04);
    let torque_rate_nm_s = Vector3::new(1e-4, -6e-5, 8e-5);
    let ramp_s = |t: Time| (t.as_secs_f64() - 0.5).max(0.0);
    let tau = ms(250);
    let mut worst_by_trend = Vec::new();
    for disturbance_trend_s in [0.0, 1.0] {
        let config =
            ReplayPredictorConfig { disturbance_rate_per_s: 10.0, disturbance_trend_s, ..Default::default() };
        let mut p = ReplayPredictor::new(&config, &nominal, IdleHold::HoverWrench);
        let mut state = RigidBodyState { position_m: Vector3::new(0.0, 0.0, 1.0), ..Default::default() };
        let mut history = vec![state];
        let mut predictions: Vec<(Time, RigidBodyState)> = Vec::new();
        for i in 0..5000_i64 {
            let now = ms(i);
            if i % 5 == 0 && now >= tau {
                let sample = now - tau;
                p.on_measurement(now, sample, &history[(sample.as_nanos() / 1_000_000) as usize]);
                p.on_acting(sample, &Acting::Wrench(hover));
            }
            if i % 2 == 0 && i >= 60 {
                let apply = now + tau;
                if let Some(pred) = p.predict(now, apply) {
                    predictions.push((apply, pred));
                }
                p.on_command(now, apply, &hover);
            }
            let external = ExternalWrench {
                force_world_n: force_rate_n_s * ramp_s(now),
                torque_body_nm: torque_rate_nm_s * ramp_s(now),
            };
            state = step_rigid_body(&plant, &state, &hover, &external, 1e-3);
            history.push(state);
        }
        let worst = predictions
            .iter()
            .filter(|(t, _)| *t >= ms(2500))
            .filter_map(|(t, pred)| history.get((t.as_nanos() / 1_000_000) as usize).map(|s| (pred, s)))
            .map(|(pred, s)| (pred.position_m - s.position_m).norm())
            .fold(0.0, f64::max);
        println!("disturbance_trend_s {disturbance_trend_s}: worst position error {worst:.3e} m");
        match p.disturbance_rate_estimate() {
            // The slope learnt within 2 % (the filter has converged 2 s
            // after the ramp's start at 10 1/s; what is left is the lag of
            // the 1 ms plant's disturbance against its 5 ms residuals).
            Some(rate) => {
                assert!(disturbance_trend_s > 0.0);
                let (f, t) = (rate.force_world_n, rate.torque_body_nm);
                assert!((f - force_rate_n_s).norm() < 0.02 * force_rate_n_s.norm(), "{f:?}");
                assert!((t - torque_rate_nm_s).norm() < 0.02 * torque_rate_nm_s.norm(), "{t:?}");
            }
            None => assert_eq!(disturbance_trend_s, 0.0),
        }
        assert!(worst.is_finite());
        worst_by_trend.push(worst);
    }
    // Held, the estimate is what the disturbance was a backward delay and
    // an observer lag ago, and it is held over a 0.5 s horizon: the error
    // grows with the ramp. Extrapolated, a ramp is followed exactly but for
    // the observer's transient.
    // (7e-9 against 5e-3 m when written.)
    assert!(worst_by_trend[1] < 1e-3 * worst_by_trend[0], "{worst_by_trend:?}");
}
