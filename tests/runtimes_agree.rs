//! Lockstep and live runs of the same scenario agree (issue 7), here with a
//! vehicle clock offset by 3.2 s and drifting 50 ppm, so the live run also
//! exercises ping/pong clock sync end to end.

use std::process::Command;

fn run(runtime_flag: Option<&str>, json: &std::path::Path) -> serde_json::Value {
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/ch5-regulation.toml");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_teleop"));
    cmd.args(["run", scenario, "--quiet", "--rerun", "off", "--json", json.to_str().unwrap()]);
    cmd.args([
        "--set",
        "vehicle.clock.offset_s=3.2",
        "--set",
        "vehicle.clock.drift_ppm=50",
        "--set",
        "ground.wait_for_clock_estimate=true",
    ]);
    if let Some(flag) = runtime_flag {
        cmd.arg(flag);
    }
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "teleop run failed: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap()
}

#[test]
fn lockstep_and_live_agree_on_the_metrics() {
    let dir = std::env::temp_dir().join(format!("teleop-agree-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let lockstep = run(Some("--lockstep"), &dir.join("lockstep.json"));
    let live = run(None, &dir.join("live.json"));
    assert_eq!(lockstep["runtime"], "lockstep");
    assert_eq!(live["runtime"], "live");
    assert_eq!(lockstep["stable"], true);
    assert_eq!(live["stable"], true);
    let (a, b) = (&lockstep["vehicles"][0], &live["vehicles"][0]);
    // Tolerance 10 % on RMS and 1.5 s on settling: the live loop runs on a
    // 1 ms timer (control near 900 Hz instead of 1 kHz, millisecond
    // scheduling jitter) and its clock estimate is off by a fraction of a
    // millisecond; measured RMS differences are about 2 %. Settling is the
    // last exit from the 2 cm band, on the tail of a slow oscillation: a
    // millimetre of difference can move it by up to half a period (about
    // 1 s; 1.03 s seen on a loaded machine).
    for axis in 0..3 {
        let (ra, rb) =
            (a["rms_position_m"][axis].as_f64().unwrap(), b["rms_position_m"][axis].as_f64().unwrap());
        assert!((ra - rb).abs() <= 0.1 * ra, "axis {axis}: rms lockstep {ra} vs live {rb}");
        let (sa, sb) =
            (a["settling_time_s"][axis].as_f64().unwrap(), b["settling_time_s"][axis].as_f64().unwrap());
        assert!((sa - sb).abs() <= 1.5, "axis {axis}: settling lockstep {sa} s vs live {sb} s");
    }
    let late = b["packets"]["cmd_late"].as_u64().unwrap();
    let sent = b["packets"]["cmd_sent"].as_u64().unwrap();
    // A clock estimate off by the 3.2 s offset would make almost every
    // command late (or hold it 3.2 s). With the estimate right, lateness is
    // set by the 2 ms transport margin against scheduling jitter: about 2 %
    // usually, up to 20 % seen on a loaded 2-core machine when the
    // minimum-RTT estimate lands a fraction of a millisecond off. Bound 25 %.
    assert!(late * 4 < sent, "{late} of {sent} live commands were late: the clock estimate is off");
}
