//! Scenario files: every shipped file loads, bad ones are refused with the
//! field named, overrides are checked like the file.

use std::path::Path;
use teleop_scenarios::{Override, Scenario, ScenarioError};

fn parse(text: &str, sets: &[&str]) -> Result<Scenario, ScenarioError> {
    let overrides: Vec<Override> = sets.iter().map(|s| s.parse().unwrap()).collect();
    Scenario::from_toml_str(text, Path::new("test.toml"), &overrides)
}

fn refused(text: &str, sets: &[&str]) -> String {
    parse(text, sets).unwrap_err().to_string()
}

#[test]
fn every_shipped_scenario_loads() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut count = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml")
            && path.file_name().is_some_and(|n| n != "Cargo.toml")
        {
            let scenario = Scenario::load(&path, &[]).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert!(!scenario.name.is_empty());
            count += 1;
        }
    }
    assert!(count >= 2, "found {count} scenario files");
}

#[test]
fn unknown_keys_are_refused_with_their_name() {
    let e = refused("duration_s = 1.0\n[vehicle]\nmas_kg = 1.0\n", &[]);
    assert!(e.contains("mas_kg"), "{e}");
    let e = refused("duration_s = 1.0\nduraton = 2\n", &[]);
    assert!(e.contains("duraton"), "{e}");
    let e = refused("duration_s = 1.0\n[netsim.forward]\ndelay = 0.1\n", &[]);
    assert!(e.contains("delay"), "{e}");
}

#[test]
fn missing_required_fields_are_refused() {
    let e = refused("seed = 3\n", &[]);
    assert!(e.contains("duration_s"), "{e}");
}

#[test]
fn out_of_range_values_are_refused_with_the_field_named() {
    let e = refused("duration_s = -1.0\n", &[]);
    assert!(e.contains("duration_s"), "{e}");
    let e = refused("duration_s = 1.0\n[netsim.forward]\ndelay_s = -0.1\n", &[]);
    assert!(e.contains("forward.delay_s"), "{e}");
    let e = refused("duration_s = 1.0\n[netsim.backward.loss]\nmodel = \"bernoulli\"\np = 1.5\n", &[]);
    assert!(e.contains("backward.loss.p"), "{e}");
    let e = refused("duration_s = 1.0\n[metrics]\nband_m = 0.0\n", &[]);
    assert!(e.contains("metrics.band_m"), "{e}");
    let e = refused("duration_s = 1.0\n[ground]\ncontrol_rate_hz = 0.0\n", &[]);
    assert!(e.contains("control_rate_hz"), "{e}");
    let e = refused("duration_s = 1.0\n[vehicle]\npreset = \"nope\"\n", &[]);
    assert!(e.contains("preset") || e.contains("nope"), "{e}");
    for trend in ["-0.1", "11.0", "nan"] {
        let e = refused(
            "duration_s = 1.0\n[ground.predictor]\nkind = \"replay\"\n",
            &[&format!("ground.predictor.disturbance_trend_s={trend}")],
        );
        assert!(e.contains("disturbance_trend_s"), "{trend}: {e}");
    }
}

#[test]
fn overrides_are_applied_and_checked_like_the_file() {
    let s =
        parse("duration_s = 1.0\n", &["netsim.forward.delay_s=0.3", "ground.predictor.kind=replay"]).unwrap();
    assert_eq!(s.netsim.forward.delay_s, 0.3);
    assert_eq!(s.ground.predictor.kind(), "replay");
    // The ground is told the nominal delay unless the file sets it.
    assert_eq!(s.ground.forward_delay_nominal_s, 0.3);
    let s =
        parse("duration_s = 1.0\n[ground]\nforward_delay_nominal_s = 0.2\n", &["netsim.forward.delay_s=0.3"])
            .unwrap();
    assert_eq!(s.ground.forward_delay_nominal_s, 0.2);

    let e = refused("duration_s = 1.0\n", &["netsim.forward.dleay_s=0.3"]);
    assert!(e.contains("dleay_s"), "{e}");
    let e = refused("duration_s = 1.0\n", &["netsim.forward.delay_s=-2"]);
    assert!(e.contains("forward.delay_s"), "{e}");
    let e = refused("duration_s = 1.0\n", &["duration_s.x=1"]);
    assert!(e.contains("duration_s"), "{e}");
    assert!("novalue".parse::<Override>().is_err());
    assert!("a..b=1".parse::<Override>().is_err());
}

#[test]
fn fleet_ids_must_be_unique() {
    let text = "duration_s = 1.0\n[[fleet]]\nid = 1\n[[fleet]]\nid = 1\n";
    assert!(refused(text, &[]).contains("fleet"));
}

#[test]
fn the_ground_is_told_a_fifo_links_upper_tail_and_an_overtaking_links_delay_plus_jitter() {
    let link = |ordering: &str| {
        [
            "netsim.forward.delay_s=0.5".to_string(),
            "netsim.forward.jitter_s=0.02".to_string(),
            "netsim.forward.distribution=normal".to_string(),
            format!("netsim.forward.ordering={ordering}"),
            "ground.control_rate_hz=1000.0".to_string(),
        ]
    };
    let with = |sets: &[String], extra: &[&str]| {
        let mut all: Vec<&str> = sets.iter().map(String::as_str).collect();
        all.extend_from_slice(extra);
        parse("duration_s = 1.0\n", &all).unwrap()
    };
    // Overtaking: the repeats make up for slow packets; delay plus jitter.
    let overtake = with(&link("overtake"), &[]);
    assert_eq!(overtake.ground.forward_delay_nominal_s, 0.52);
    // FIFO at 1 kHz: the commands' p99.5 is near 3 standard deviations past
    // the delay (0.561 s when written); the backward link keeps delay plus
    // jitter (states are not repeated).
    let fifo = with(&link("fifo"), &["netsim.backward.delay_s=0.5", "netsim.backward.jitter_s=0.02"]);
    let nominal = fifo.ground.forward_delay_nominal_s;
    assert!(nominal > 0.5 + 2.5 * 0.02 && nominal < 0.5 + 5.0 * 0.02, "{nominal}");
    assert_eq!(fifo.ground.backward_delay_nominal_s, 0.52);
    // The same for every run seed: a property of the link.
    let other_seed = with(&link("fifo"), &["seed=99"]);
    assert_eq!(other_seed.ground.forward_delay_nominal_s, nominal);
    // Given, it is kept.
    let given = with(&link("fifo"), &["ground.forward_delay_nominal_s=0.6"]);
    assert_eq!(given.ground.forward_delay_nominal_s, 0.6);
}
