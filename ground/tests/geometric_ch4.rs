//! Chapter 4 claims (SPEC 7, ch4-cg-I / -II): on the helix with the CG off
//! the geometric centre, the adaptive controller's CG compensation lowers
//! the horizontal RMS error (f450-1kg vehicle, table 4.1, the thesis's
//! simplified translational model (4.2), ideal actuation, 1 kHz, 60 s).

mod geometric_support;

use geometric_support::*;
use nalgebra::Vector3;
use teleop_ground::controllers::adaptive::{AdaptiveConfig, AdaptiveController};
use teleop_model::dynamics::{RigidBodyModel, TranslationModel};

fn model(r_g: [f64; 3]) -> RigidBodyModel {
    RigidBodyModel {
        r_g_body_m: Vector3::from(r_g),
        translation: TranslationModel::SimplifiedCh4,
        ..RigidBodyModel::centred(1.0, F450_INERTIA)
    }
}

/// Section 4.4's bounds for scenario I; scenario II's true CG lies outside
/// them, so for it the bounds and the initial estimate are doubled (the
/// thesis does not state them).
fn config(scale: f64, cg_compensation_enabled: bool) -> AdaptiveConfig {
    let d = AdaptiveConfig::default();
    AdaptiveConfig {
        cg_compensation_enabled,
        cg_min_m: d.cg_min_m.map(|v| v * scale),
        cg_max_m: d.cg_max_m.map(|v| v * scale),
        initial_cg_m: d.initial_cg_m.map(|v| v * scale),
        ..d
    }
}

struct Outcome {
    stats: RunStats,
    cg_m: Vector3<f64>,
    mass_kg: f64,
    max_asymmetry: f64,
    cg_range: [(f64, f64); 3],
}

fn run_ch4(cfg: &AdaptiveConfig, r_g: [f64; 3]) -> Outcome {
    cfg.validate().unwrap();
    let mut c = AdaptiveController::new(cfg, &nominal(1.0, F450_INERTIA));
    let mut max_asymmetry: f64 = 0.0;
    let mut cg_range = [(f64::INFINITY, f64::NEG_INFINITY); 3];
    let stats = Scenario::thesis(model(r_g), Disturbance::None).run(&mut c, helix, |_, _, c, _| {
        let e = c.estimates();
        max_asymmetry = max_asymmetry.max((e.inertia_kg_m2 - e.inertia_kg_m2.transpose()).norm());
        for (range, r) in cg_range.iter_mut().zip(e.cg_body_m.iter()) {
            range.0 = range.0.min(*r);
            range.1 = range.1.max(*r);
        }
    });
    let e = c.estimates();
    Outcome { stats, cg_m: e.cg_body_m, mass_kg: e.mass_kg, max_asymmetry, cg_range }
}

fn compare(scale: f64, r_g: [f64; 3], label: &str) -> (Outcome, Outcome) {
    let with = run_ch4(&config(scale, true), r_g);
    let without = run_ch4(&config(scale, false), r_g);
    println!(
        "{label}: with {:?} without {:?}; cg_hat {} m_hat {}",
        with.stats.rms_m, without.stats.rms_m, with.cg_m, with.mass_kg
    );
    for i in 0..2 {
        assert!(
            with.stats.rms_m[i] < without.stats.rms_m[i],
            "axis {i}: {:?} vs {:?}",
            with.stats.rms_m,
            without.stats.rms_m
        );
    }
    (with, without)
}

#[test]
fn cg_compensation_lowers_horizontal_rms_scenario_i() {
    let (with, without) = compare(1.0, [0.02, 0.02, 0.01], "ch4-cg-I");
    // Section 4.4: the mass estimate (0.9 kg at start) tends to ~0.99 kg;
    // we accept 0.95..1.05.
    assert!((with.mass_kg - 1.0).abs() < 0.05, "m_hat = {}", with.mass_kg);
    // Thesis y RMS: 0.1157 with, 0.2652 without; ours 0.121 / 0.263: within
    // 15 %. (Our x, 0.445 / 0.478 against 0.2627 / 0.3287, is dominated by
    // the 2 m initial error of the helix start and is not asserted; the
    // thesis does not state its horizon.)
    assert!((with.stats.rms_m[1] / 0.1157 - 1.0).abs() < 0.15, "{:?}", with.stats.rms_m);
    assert!((without.stats.rms_m[1] / 0.2652 - 1.0).abs() < 0.15, "{:?}", without.stats.rms_m);
}

#[test]
fn cg_compensation_lowers_horizontal_rms_scenario_ii() {
    let (_, without) = compare(2.0, [0.04, 0.04, 0.02], "ch4-cg-II");
    // Without compensation the bounds play no part: thesis y RMS 0.5049,
    // ours 0.494, within 10 %.
    assert!((without.stats.rms_m[1] / 0.5049 - 1.0).abs() < 0.1, "{:?}", without.stats.rms_m);
}

#[test]
fn estimates_stay_symmetric_and_inside_the_projection_set() {
    // A true CG beyond r_Gmax drives the estimate into the projection band;
    // it must never leave [r_Gmin, r_Gmax], and the inertia estimate must
    // stay symmetric to rounding (1e-15 relative to |I| ~ 0.02).
    let cfg = AdaptiveConfig::default();
    let out = run_ch4(&cfg, [0.06, 0.06, 0.03]);
    assert!(out.max_asymmetry < 1e-16, "asymmetry {}", out.max_asymmetry);
    for i in 0..3 {
        let (lo, hi) = out.cg_range[i];
        println!("cg[{i}] range [{lo}, {hi}] within [{}, {}]", cfg.cg_min_m[i], cfg.cg_max_m[i]);
        assert!(lo >= cfg.cg_min_m[i] && hi <= cfg.cg_max_m[i], "axis {i}: [{lo}, {hi}]");
    }
    // The projection was exercised: some axis got within sigma of its bound.
    let s = cfg.cg_projection_margin_m;
    assert!(
        (0..3).any(|i| out.cg_range[i].1 >= cfg.cg_max_m[i] - s || out.cg_range[i].0 <= cfg.cg_min_m[i] + s)
    );
}
