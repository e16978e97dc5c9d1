//! References: analytic derivatives against finite differences, continuity.

use nalgebra::Vector3;
use std::f64::consts::PI;
use teleop_ground::reference::{
    FlightPlanReference, HelixReference, HoverReference, ReferenceConfig, Waypoint, WaypointsReference,
};
use teleop_model::frames::wrap_angle_rad;

fn waypoints() -> ReferenceConfig {
    ReferenceConfig::Waypoints(WaypointsReference {
        waypoints: vec![
            Waypoint { time_s: 1.0, position_m: [0.0, 0.0, 1.0], yaw_rad: 3.0 },
            Waypoint { time_s: 4.0, position_m: [2.0, -1.0, 2.0], yaw_rad: -3.0 },
            Waypoint { time_s: 6.5, position_m: [2.0, 3.0, 1.5], yaw_rad: 0.5 },
        ],
    })
}

/// Central differences, step h = 1e-4 s: truncation error h^2/6 |f'''|, a
/// few 1e-8 for these references; rounding ~1e-16/h = 1e-12. The tolerance
/// 1e-6 (relative to max(1, |value|)) sits well above both.
fn check_derivatives(r: &ReferenceConfig, times: &[f64]) {
    let h = 1e-4;
    let tol = |v: f64| 1e-6 * v.abs().max(1.0);
    for &t in times {
        let (m, s, p) = (r.sample(t - h), r.sample(t), r.sample(t + h));
        let d = |a: Vector3<f64>, b: Vector3<f64>| (b - a) / (2.0 * h);
        let checks = [
            ("velocity", d(m.position_m, p.position_m), s.velocity_m_s),
            ("acceleration", d(m.velocity_m_s, p.velocity_m_s), s.acceleration_m_s2),
            ("jerk", d(m.acceleration_m_s2, p.acceleration_m_s2), s.jerk_m_s3),
        ];
        for (name, fd, analytic) in checks {
            assert!(
                (fd - analytic).amax() < tol(analytic.amax()),
                "{name} at {t}: fd {fd:?} vs {analytic:?}"
            );
        }
        let yaw_rate_fd = wrap_angle_rad(p.yaw_rad - m.yaw_rad) / (2.0 * h);
        assert!((yaw_rate_fd - s.yaw_rate_rad_s).abs() < tol(s.yaw_rate_rad_s), "yaw rate at {t}");
        let yaw_acc_fd = (p.yaw_rate_rad_s - m.yaw_rate_rad_s) / (2.0 * h);
        assert!((yaw_acc_fd - s.yaw_accel_rad_s2).abs() < tol(s.yaw_accel_rad_s2), "yaw accel at {t}");
    }
}

#[test]
fn analytic_derivatives_match_finite_differences() {
    let times: Vec<f64> = (0..40).map(|i| 0.37 + 0.29 * i as f64).collect();
    check_derivatives(&ReferenceConfig::Helix(HelixReference::default()), &times);
    check_derivatives(&waypoints(), &[0.5, 1.3, 2.0, 3.1, 3.99, 4.2, 5.0, 6.4, 7.0]);
    check_derivatives(&ReferenceConfig::Hover(HoverReference::default()), &[0.0, 5.0]);
    // The flight plan away from its phase boundaries.
    check_derivatives(
        &ReferenceConfig::FlightPlan(FlightPlanReference::default()),
        &[2.0, 9.5, 10.5, 33.3, 77.7, 89.5, 95.0, 105.0, 120.0],
    );
}

#[test]
fn helix_is_the_thesis_helix_heading_along_its_velocity() {
    let r = ReferenceConfig::Helix(HelixReference::default());
    for t in [0.0, 3.0, 12.5, 40.0] {
        let s = r.sample(t);
        let expected = Vector3::new(2.0 * (PI * t / 10.0).cos(), 2.0 * (PI * t / 10.0).sin(), t / 2.0);
        // Same closed form, so rounding only (1e-12).
        assert!((s.position_m - expected).norm() < 1e-12);
        let heading = s.velocity_m_s.y.atan2(s.velocity_m_s.x);
        assert!(wrap_angle_rad(s.yaw_rad - heading).abs() < 1e-12);
        assert!((s.yaw_rate_rad_s - PI / 10.0).abs() < 1e-12);
    }
}

#[test]
fn flight_plan_is_continuous_in_position_and_follows_the_plan() {
    let plan = FlightPlanReference::default();
    let r = ReferenceConfig::FlightPlan(plan.clone());
    // Across each boundary a 1 us step moves at most v_max * 1 us (0.63 m/s
    // on the circle), so a jump would show as more than 1e-5 m.
    for tb in [0.0, 10.0, 90.0, 100.0, 110.0] {
        let (a, b) = (r.sample(tb - 1e-6), r.sample(tb + 1e-6));
        assert!((a.position_m - b.position_m).norm() < 1e-5, "jump at {tb}: {a:?} {b:?}");
    }
    // The plan's landmarks (rounding-level tolerance 1e-9).
    assert!((r.sample(10.0).position_m - Vector3::new(0.0, 0.0, 5.0)).norm() < 1e-9);
    let on_circle = r.sample(25.0).position_m;
    assert!(((on_circle - Vector3::new(-2.0, 0.0, 5.0)).norm() - 2.0).abs() < 1e-9, "radius 2 m at 5 m");
    assert!((on_circle.z - 5.0).abs() < 1e-12);
    assert!((r.sample(20.0).position_m - Vector3::new(-4.0, 0.0, 5.0)).norm() < 1e-9, "half period at 20 s");
    assert!((r.sample(95.0).velocity_m_s).norm() < 1e-12, "hover phase");
    assert!((r.sample(105.0).velocity_m_s.z + 0.5).abs() < 1e-12, "descent at 0.5 m/s");
    assert!((r.sample(200.0).position_m - Vector3::zeros()).norm() < 1e-9, "lands where it started");
}

#[test]
fn waypoints_are_continuous_to_acceleration() {
    let r = waypoints();
    for tb in [1.0, 4.0, 6.5] {
        let (a, b) = (r.sample(tb - 1e-7), r.sample(tb + 1e-7));
        // Continuity: a 0.2 us window moves position, velocity and
        // acceleration by at most (max rate) * 2e-7; 1e-5 would be a jump.
        assert!((a.position_m - b.position_m).norm() < 1e-5, "position at {tb}");
        assert!((a.velocity_m_s - b.velocity_m_s).norm() < 1e-5, "velocity at {tb}");
        assert!((a.acceleration_m_s2 - b.acceleration_m_s2).norm() < 1e-5, "acceleration at {tb}");
        assert!(wrap_angle_rad(a.yaw_rad - b.yaw_rad).abs() < 1e-5, "yaw at {tb}");
    }
    // The yaw from 3.0 to -3.0 takes the short way through pi (0.28 rad).
    let mid = r.sample(2.5);
    assert!(wrap_angle_rad(mid.yaw_rad - PI).abs() < 0.15, "yaw mid-turn {}", mid.yaw_rad);
    assert!(mid.yaw_rate_rad_s > 0.0);
    assert!((r.sample(4.0).position_m - Vector3::new(2.0, -1.0, 2.0)).norm() < 1e-12);
}

#[test]
fn validation_names_the_field() {
    let mut w = WaypointsReference::default();
    w.waypoints[1].time_s = -1.0;
    let err = ReferenceConfig::Waypoints(w).validate().expect_err("times must increase").to_string();
    assert!(err.starts_with("waypoints[1].time_s"), "{err}");
    let f = FlightPlanReference { period_s: 0.0, ..Default::default() };
    let err = ReferenceConfig::FlightPlan(f).validate().expect_err("period must be positive").to_string();
    assert!(err.starts_with("period_s"), "{err}");
}

#[test]
fn a_blended_helix_starts_at_rest_where_asked_and_joins_the_helix_smoothly() {
    let blend =
        HelixReference { blend_in_s: 3.0, blend_from_m: [0.0, 0.0, 1.0], ..HelixReference::default() };
    let r = ReferenceConfig::Helix(blend.clone());
    let plain = ReferenceConfig::Helix(HelixReference::default());
    // At rest at the start point (the min-jerk blend's s, s', s'' are 0 at
    // u = 0: exact).
    let start = r.sample(0.0);
    assert_eq!(start.position_m, Vector3::new(0.0, 0.0, 1.0));
    assert_eq!(start.velocity_m_s, Vector3::zeros());
    assert_eq!(start.acceleration_m_s2, Vector3::zeros());
    // From the blend's end on, the helix itself (same closed form: 1e-12).
    for t in [3.0, 3.5, 20.0] {
        let (a, b) = (r.sample(t), plain.sample(t));
        assert!((a.position_m - b.position_m).norm() < 1e-12, "at {t}");
        assert!((a.velocity_m_s - b.velocity_m_s).norm() < 1e-12, "at {t}");
    }
    // Continuous to the acceleration across the join: a 0.2 us window
    // moves them by at most 1e-6 (their rates are at most a few units).
    let (a, b) = (r.sample(3.0 - 1e-7), r.sample(3.0 + 1e-7));
    assert!((a.position_m - b.position_m).norm() < 1e-6);
    assert!((a.velocity_m_s - b.velocity_m_s).norm() < 1e-6);
    assert!((a.acceleration_m_s2 - b.acceleration_m_s2).norm() < 1e-6);
    // The analytic derivatives inside the blend (the heading needs a
    // horizontal speed, so not at t = 0).
    check_derivatives(&r, &[0.2, 0.9, 1.5, 2.2, 2.95]);
    // Bad input is refused by name.
    let bad = HelixReference { blend_in_s: -1.0, ..HelixReference::default() };
    assert!(bad.validate().is_err_and(|e| e.to_string().contains("blend_in_s")));
    let bad = HelixReference { blend_from_m: [0.0, f64::NAN, 0.0], ..blend };
    assert!(bad.validate().is_err_and(|e| e.to_string().contains("blend_from_m")));
}

#[test]
fn a_helix_started_late_rests_at_its_start_until_then_and_is_the_helix_shifted_after() {
    let late = ReferenceConfig::Helix(HelixReference { start_s: 0.5, ..HelixReference::default() });
    let plain = ReferenceConfig::Helix(HelixReference::default());
    let start = plain.sample(0.0);
    // Before: at rest at the helix's t = 0 point, heading as there (along
    // its initial velocity, +y: pi/2).
    for t in [0.0, 0.2, 0.4999] {
        let r = late.sample(t);
        assert_eq!(r.position_m, start.position_m, "at {t}");
        assert_eq!(r.yaw_rad, start.yaw_rad, "at {t}");
        assert!((r.yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(r.velocity_m_s, Vector3::zeros(), "at {t}");
        assert_eq!(r.acceleration_m_s2, Vector3::zeros(), "at {t}");
        assert_eq!((r.yaw_rate_rad_s, r.yaw_accel_rad_s2), (0.0, 0.0), "at {t}");
    }
    // From then on, the helix on its own clock (the same closed form at a
    // shifted time; 1e-12 for the rounding of t - start_s).
    for t in [0.5, 0.75, 10.0, 59.5] {
        let (a, b) = (late.sample(t), plain.sample(t - 0.5));
        assert!((a.position_m - b.position_m).norm() < 1e-12, "at {t}");
        assert!((a.velocity_m_s - b.velocity_m_s).norm() < 1e-12, "at {t}");
        assert!((a.jerk_m_s3 - b.jerk_m_s3).norm() < 1e-12, "at {t}");
    }
    // With a blend, the blend starts late too.
    let blend =
        HelixReference { blend_in_s: 2.0, blend_from_m: [0.0, 0.0, 1.0], ..HelixReference::default() };
    let late_blend = ReferenceConfig::Helix(HelixReference { start_s: 1.0, ..blend.clone() });
    let blend = ReferenceConfig::Helix(blend);
    assert_eq!(late_blend.sample(0.3).position_m, Vector3::new(0.0, 0.0, 1.0));
    assert!((late_blend.sample(2.0).position_m - blend.sample(1.0).position_m).norm() < 1e-12);
    let bad = HelixReference { start_s: -0.1, ..HelixReference::default() };
    assert!(bad.validate().is_err_and(|e| e.to_string().contains("start_s")));
}
