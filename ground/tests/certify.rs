//! Certificate of the chapter-5 predictor (SPEC 5.1, section 9 item 5).

mod ch5_support;

use ch5_support::thesis_ch5;
use teleop_ground::certify::{auto_gains, certify, Prop52Bounds};
use teleop_ground::predictors::{Ch5Gains, Ch5Model};

/// The figure SPEC 5.1 quotes for k = 4, to its four decimals.
#[allow(clippy::approx_constant)]
const TAU_MAX_K4_S: f64 = 0.3927;

fn cert(gains: &Ch5Gains, tau_f: f64, tau_b: f64) -> teleop_ground::Certificate {
    let nominal = thesis_ch5();
    certify(gains, Ch5Model::RigidBody, tau_f, tau_b, &nominal, &Prop52Bounds::default_for(&nominal))
}

#[test]
fn k4_allows_0_3927_s() {
    let c = cert(&Ch5Gains { k: [4.0; 12] }, 0.1, 0.1);
    // pi / 8 = 0.392699...; 1e-4 is the stated precision.
    assert!((c.tau_max_s - TAU_MAX_K4_S).abs() < 1e-4, "{}", c.tau_max_s);
    assert!((c.channels[0].tau_max_s - std::f64::consts::PI / 8.0).abs() < 1e-15);
}

#[test]
fn table_5_1_passes_at_0_1_plus_0_1_and_fails_at_1_plus_1() {
    let gains = Ch5Gains::table_5_1();
    let short = cert(&gains, 0.1, 0.1);
    println!("{short}");
    assert!(short.ok());
    assert!((short.tau_max_s - TAU_MAX_K4_S).abs() < 1e-4);
    let long = cert(&gains, 1.0, 1.0);
    assert!(!long.ok());
    // Only the k = 4 channels (k tau = 8) and the k = 2 ones (k tau = 4) fail.
    assert!(long.channels.iter().all(|ch| !ch.stable));
    let text = long.to_string();
    assert!(text.contains("REFUSED") && text.contains("q_phi"), "{text}");
    // Between the two: 0.18 s each way passes, 0.2 s each way fails.
    assert!(cert(&gains, 0.18, 0.18).ok());
    assert!(!cert(&gains, 0.2, 0.2).ok());
}

#[test]
fn proposition_5_2_fails_for_the_thesis_gains() {
    let gains = Ch5Gains::table_5_1();
    let c = cert(&gains, 0.1, 0.1);
    // gamma >= 2 (gamma_1 >= 1, gamma_2 >= 1) while lambda_m(K) = 2.
    assert!(c.gamma >= 2.0 && c.lambda_min_k == 2.0 && c.lambda_min_k2 == 4.0, "{c:?}");
    assert!(!c.prop52_ok(), "margin {}", c.prop52_margin);
    // Even with zero delay, zero rates and U_bar -> 0 it cannot hold.
    let nominal = thesis_ch5();
    let best = certify(
        &gains,
        Ch5Model::RigidBody,
        0.0,
        0.0,
        &nominal,
        &Prop52Bounds { rate_bound_rad_s: 0.0, thrust_bound_n: 0.0, q: 1.0 },
    );
    assert!((best.gamma - 2.0).abs() < 1e-12);
    assert!(best.prop52_margin <= 0.0, "{}", best.prop52_margin);
    // ...yet the exact bound certifies those gains.
    assert!(c.ok());
}

#[test]
fn auto_gains_pass_at_two_seconds_total() {
    let g = auto_gains(2.0);
    let c = cert(&g, 1.0, 1.0);
    assert!(c.ok(), "{c}");
    // k tau = 1/e in every channel (rounding only).
    assert!(c.channels.iter().all(|ch| (ch.k_tau - (-1.0f64).exp()).abs() < 1e-12));
}

#[test]
fn the_thesis_model_is_certified_to_its_measured_margin_only() {
    // (5.6)'s small-angle model against a rigid body: k tau < 1, not pi/2
    // (ch5-regulation diverges at k tau = 1.2; scenarios/tests/ch5.rs).
    let nominal = thesis_ch5();
    let gains = Ch5Gains::table_5_1();
    let thesis =
        |d: f64| certify(&gains, Ch5Model::Thesis, d, d, &nominal, &Prop52Bounds::default_for(&nominal));
    assert!(thesis(0.12).ok(), "{}", thesis(0.12));
    let refused = thesis(0.15);
    assert!(!refused.ok());
    // k = 4: tau_max = 1 / 4 s, to rounding.
    assert!((refused.tau_max_s - 0.25).abs() < 1e-12, "{}", refused.tau_max_s);
    let text = refused.to_string();
    assert!(text.contains("thesis model (1.3)") && text.contains("REFUSED"), "{text}");
    // The same gains and delay with the rigid-body model: certified.
    assert!(cert(&gains, 0.15, 0.15).ok());
}
