//! Chapter-5 backstepping controller: exact hover, finite output anywhere.

mod ch5_support;

use ch5_support::thesis_ch5;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use teleop_ground::controllers::backstepping::{BacksteppingConfig, BacksteppingController};
use teleop_ground::controllers::{Controller, ReferenceSample};
use teleop_model::frames::{project_to_so3, rotation_about, world_from_body_from_euler_zyx, GRAVITY_M_S2};
use teleop_model::RigidBodyState;
use teleop_protocol::Time;

#[test]
fn exact_hover_at_zero_error() {
    let nominal = thesis_ch5();
    let mut c = BacksteppingController::new(&BacksteppingConfig::default(), &nominal);
    let yaw = 0.7;
    let target = Vector3::new(1.0, -2.0, 3.0);
    let state = RigidBodyState {
        position_m: target,
        world_from_body: world_from_body_from_euler_zyx(&Vector3::new(0.0, 0.0, yaw)),
        ..Default::default()
    };
    let reference = ReferenceSample::hover(target, yaw);
    for i in 0..10 {
        let w = c.command(Time::from_millis(2 * i), &state, &reference);
        // Pure arithmetic on exact zeros: only rounding of m g (1e-12).
        assert!((w.thrust_n - nominal.mass_kg * GRAVITY_M_S2).abs() < 1e-12, "thrust {}", w.thrust_n);
        assert!(w.torque_body_nm.norm() < 1e-12, "torque {:?}", w.torque_body_nm);
    }
}

#[test]
fn responds_in_the_right_direction() {
    // Below the target: more thrust than hover. Target ahead in +x (yaw 0):
    // pitch forward (positive theta_d tilts b3 towards +x).
    let nominal = thesis_ch5();
    let mut c = BacksteppingController::new(&BacksteppingConfig::default(), &nominal);
    let state = RigidBodyState::default();
    let terms = c.terms(Time::ZERO, &state, &ReferenceSample::hover(Vector3::new(1.0, 0.0, 0.5), 0.0));
    assert!(terms.u1_n > nominal.mass_kg * GRAVITY_M_S2);
    assert!(terms.theta_d_rad > 0.0 && terms.phi_d_rad.abs() < 1e-12, "{terms:?}");
    // Target in +y: roll negative (phi > 0 tilts b3 towards -y).
    let terms =
        c.terms(Time::from_millis(2), &state, &ReferenceSample::hover(Vector3::new(0.0, 1.0, 0.0), 0.0));
    assert!(terms.phi_d_rad < 0.0, "{terms:?}");
}

#[test]
fn finite_output_for_random_and_extreme_inputs() {
    let nominal = thesis_ch5();
    let config = BacksteppingConfig::default();
    let mut c = BacksteppingController::new(&config, &nominal);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let big = [1e-3, 1.0, 1e3, 1e6, 1e12, 1e300];
    let mut states = Vec::new();
    for _ in 0..2000 {
        let scale = big[rng.random_range(0..big.len())];
        let mut v = || {
            Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            )
        };
        let axis = v();
        let s = RigidBodyState {
            position_m: v() * scale,
            velocity_m_s: v() * scale,
            world_from_body: rotation_about(&(axis + Vector3::new(1e-9, 0.0, 0.0)), 10.0 * axis.x),
            omega_body_rad_s: v() * scale,
        };
        let r = ReferenceSample {
            position_m: v() * scale,
            velocity_m_s: v() * scale,
            acceleration_m_s2: v() * scale,
            jerk_m_s3: v() * scale,
            yaw_rad: 100.0 * axis.y,
            yaw_rate_rad_s: axis.z * scale,
            yaw_accel_rad_s2: axis.x * scale,
        };
        states.push((s, r));
    }
    // Extremes: 90 deg pitch (ZYX singularity), upside down, 90 deg roll.
    let half_pi = std::f64::consts::FRAC_PI_2;
    for euler in [
        Vector3::new(0.0, half_pi, 0.0),
        Vector3::new(0.0, -half_pi, 1.0),
        Vector3::new(std::f64::consts::PI, 0.0, 0.0),
        Vector3::new(half_pi, 0.0, 0.0),
    ] {
        let s = RigidBodyState {
            world_from_body: project_to_so3(&world_from_body_from_euler_zyx(&euler)),
            omega_body_rad_s: Vector3::new(50.0, -50.0, 20.0),
            ..Default::default()
        };
        states.push((s, ReferenceSample::hover(Vector3::new(1e6, -1e6, 1e6), 3.0)));
    }
    let m_g = nominal.mass_kg * GRAVITY_M_S2;
    for (i, (s, r)) in states.iter().enumerate() {
        let w = c.command(Time::from_millis(2 * i as i64), s, r);
        assert!(w.is_finite(), "case {i}: {w:?} for {s:?} {r:?}");
        // The guards: U1 within [0.05, 4] m g, torques within the limit.
        assert!(w.thrust_n >= config.thrust_min_ratio * m_g * (1.0 - 1e-12), "case {i}: {w:?}");
        assert!(w.thrust_n <= config.thrust_max_ratio * m_g * (1.0 + 1e-12), "case {i}: {w:?}");
        assert!(w.torque_body_nm.amax() <= config.torque_limit_nm, "case {i}: {w:?}");
    }
}

#[test]
fn desired_tilt_respects_the_limit() {
    let nominal = thesis_ch5();
    let config = BacksteppingConfig::default();
    let mut c = BacksteppingController::new(&config, &nominal);
    for (i, target) in
        [Vector3::new(1e4, 0.0, 0.0), Vector3::new(-3e3, 7e3, -1e3), Vector3::new(0.0, -1e5, 0.0)]
            .iter()
            .enumerate()
    {
        let t = c.terms(
            Time::from_millis(i as i64),
            &RigidBodyState::default(),
            &ReferenceSample::hover(*target, 0.0),
        );
        assert!(
            t.phi_d_rad.abs() <= config.tilt_limit_rad && t.theta_d_rad.abs() <= config.tilt_limit_rad,
            "{t:?}"
        );
        assert!(t.phi_d_rad.abs().max(t.theta_d_rad.abs()) > 0.5, "a large error must tilt hard: {t:?}");
    }
}
