//! Chapter 7 claims (SPEC 7, ch7-ft / -dist) on the helix (table 7.1:
//! m = 1 kg with the lee-4.34 inertia, ideal actuation, 1 kHz, 60 s): the
//! finite-time law enters and stays in the 0.02 m band sooner than the
//! exponential geometric law, and has the lower RMS under the ramp
//! disturbance. The thesis does not give the exponential law's gains; we
//! use the chapter 3 law (observer off) with table 7.1's counterparts:
//! `K_x = K_v = 2`, `K = 1`, `K_Omega = 2`.

mod geometric_support;

use geometric_support::*;
use teleop_ground::controllers::finite_time::{FiniteTimeConfig, FiniteTimeController};
use teleop_ground::controllers::geometric::{GeometricConfig, GeometricController};
use teleop_model::dynamics::RigidBodyModel;

fn exponential() -> GeometricController {
    let cfg = GeometricConfig {
        position_gain_n_m: [2.0; 3],
        velocity_gain_n_s_m: [2.0; 3],
        attitude_gain_nm: [1.0; 3],
        angular_rate_gain_nm_s_rad: [2.0; 3],
        observer_enabled: false,
        ..Default::default()
    };
    GeometricController::new(&cfg, &nominal(1.0, LEE_INERTIA))
}

fn finite_time() -> FiniteTimeController {
    FiniteTimeController::new(&FiniteTimeConfig::default(), &nominal(1.0, LEE_INERTIA))
}

fn scenario(disturbance: Disturbance) -> Scenario {
    Scenario::thesis(RigidBodyModel::centred(1.0, LEE_INERTIA), disturbance)
}

#[test]
fn finite_time_reaches_the_band_sooner() {
    let ft = scenario(Disturbance::None).run(&mut finite_time(), helix, |_, _, _, _| {});
    let ex = scenario(Disturbance::None).run(&mut exponential(), helix, |_, _, _, _| {});
    println!("ch7-ft settle finite-time {:?} s, exponential {:?} s", ft.settle_s, ex.settle_s);
    println!("ch7-ft rms finite-time {:?}, exponential {:?}", ft.rms_m, ex.rms_m);
    for i in 0..3 {
        // Both must actually settle inside the horizon for the claim to mean anything.
        assert!(ft.settle_s[i] < 50.0 && ex.settle_s[i] < 60.0, "{:?} {:?}", ft.settle_s, ex.settle_s);
        assert!(ft.settle_s[i] < ex.settle_s[i], "axis {i}: {:?} vs {:?}", ft.settle_s, ex.settle_s);
        // Table 7.2: the finite-time law within 0.02 m after ~5 s (ours
        // [3.4, 3.3, 1.7] s, the exponential [10.3, 8.9, 5.1] s vs 25 s).
        assert!(ft.settle_s[i] < 6.0, "axis {i}: {:?}", ft.settle_s);
    }
}

#[test]
fn finite_time_has_lower_rms_under_the_ramp() {
    let ft = scenario(Disturbance::Ramp).run(&mut finite_time(), helix, |_, _, _, _| {});
    let ex = scenario(Disturbance::Ramp).run(&mut exponential(), helix, |_, _, _, _| {});
    println!("ch7-dist rms finite-time {:?}, exponential {:?}", ft.rms_m, ex.rms_m);
    // The thesis reports [0.3621, 0.1880, 0.0849] vs [2.9028, 2.8644, 0.6898]
    // (ratio 4.5..15 per axis); ours are [0.247, 0.092, 0.064] vs
    // [1.11, 1.04, 0.49] (ratio 4.5..11). We assert a ratio above 3 per axis.
    for i in 0..3 {
        assert!(3.0 * ft.rms_m[i] < ex.rms_m[i], "axis {i}: {:?} vs {:?}", ft.rms_m, ex.rms_m);
    }
}
