//! `teleop px4-emu`: the PX4 emulator (`teleop_pixhawk::Px4Emulator`)
//! on a UDP port in real time, stepping at 1 kHz against the wall clock, so
//! a Pixhawk backend (or any MAVLink offboard client) can be tried without
//! hardware.

use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};
use teleop_live::mavlink_link::UdpTransport;
use teleop_pixhawk::{MavSigningKey, MavTransport, Px4Emulator};
use teleop_vehicle::{Preset, VehicleConfig};

#[derive(Debug, Args)]
pub struct Px4EmuArgs {
    /// Where to listen for the offboard client: `udp:HOST:PORT` (answers the
    /// first sender of a valid MAVLink frame, signed when --signing-key is
    /// given, and ignores every other address); default udp:127.0.0.1:14540
    /// (PX4 SITL's offboard port).
    #[arg(long, default_value = "udp:127.0.0.1:14540", value_name = "udp:HOST:PORT")]
    pub listen: String,
    /// Vehicle preset of the emulated plant: thesis-ch5, lee-4.34 or f450-1kg; default f450-1kg.
    #[arg(long, default_value = "f450-1kg")]
    pub preset: String,
    /// Scenario TOML whose [vehicle] section sets up the plant and the
    /// emulator ([vehicle.pixhawk.emulator]); replaces --preset.
    #[arg(long, value_name = "PATH")]
    pub scenario: Option<PathBuf>,
    /// Stop after this many seconds; default: run until killed.
    #[arg(long, value_name = "SECONDS")]
    pub duration_s: Option<f64>,
    /// Seed of the plant's disturbances and sensor noise; default 1.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// MAVLink 2 signing key file (64 hex digits, as `teleop keygen` writes):
    /// only frames signed with it are accepted, and everything sent is
    /// signed (PX4 with `MAV_SIGN_CFG` set); give the vehicle the same file
    /// as `vehicle.pixhawk.signing_key_path`. Default: unsigned.
    #[arg(long, value_name = "PATH")]
    pub signing_key: Option<PathBuf>,
}

pub fn px4_emu(args: Px4EmuArgs) -> Result<ExitCode> {
    let config = match &args.scenario {
        Some(path) => teleop_scenarios::Scenario::load(path, &[])?.vehicle,
        None => {
            let preset: Preset = serde_json::from_value(serde_json::Value::String(args.preset.clone()))
                .with_context(|| format!("unknown preset `{}`", args.preset))?;
            // On the ground, disarmed, until the client arms it.
            VehicleConfig { preset, ground_plane: true, ..VehicleConfig::default() }
        }
    };
    let listen = match args.listen.strip_prefix("udp:") {
        Some(addr) => format!("udpin:{addr}"),
        None => args.listen.clone(),
    };
    let key = args.signing_key.as_deref().map(MavSigningKey::load).transpose()?;
    // The link locks to its first peer under the same rules the emulator's framer applies.
    let mut link = UdpTransport::open(&listen, key.as_ref())
        .with_context(|| format!("cannot listen on {}", args.listen))?;
    let mut emulator = Px4Emulator::new(&config, args.seed)?;
    emulator.set_signing_key(key.as_ref());
    if let Some(path) = &args.signing_key {
        tracing::info!("px4-emu: MAVLink 2 signing required (key {})", path.display());
    }
    tracing::info!("px4-emu listening on {}", link.local_addr()?);
    let step = Duration::from_millis(1);
    let start = Instant::now();
    // A duration too long to represent runs until Ctrl-C.
    let end = args
        .duration_s
        .and_then(|s| Duration::try_from_secs_f64(s.max(0.0)).ok())
        .and_then(|d| start.checked_add(d));
    let mut next = start;
    let mut next_report = start;
    let (mut rx, mut tx) = (Vec::new(), Vec::new());
    loop {
        let now = Instant::now();
        if end.is_some_and(|e| now >= e) {
            break;
        }
        // Catch up on missed steps (bounded, so a stall does not spin forever).
        let mut steps = 0;
        while next <= now && steps < 100 {
            rx.clear();
            link.recv(&mut rx, 1 << 16).context("receiving")?;
            emulator.receive(&rx);
            emulator.step(step.as_secs_f64());
            tx.clear();
            emulator.take_output(&mut tx);
            if !tx.is_empty() {
                link.send(&tx).context("sending")?;
            }
            next += step;
            steps += 1;
        }
        if steps == 100 {
            next = now;
        }
        if now >= next_report {
            let s = emulator.truth();
            let dropped = link.peer_lock_stats();
            tracing::info!(
                peer = ?link.peer(),
                foreign_datagrams = dropped.foreign_datagrams,
                unverified_datagrams = dropped.unverified_datagrams,
                setpoints = emulator.stats().setpoints,
                offboard_requests = emulator.stats().offboard_requests,
                arm_requests = emulator.stats().arm_requests,
                "t {:.1} s armed {} mode {:?} position [{:.2}, {:.2}, {:.2}] m",
                emulator.time().as_secs_f64(),
                emulator.armed(),
                emulator.mode(),
                s.position_m.x,
                s.position_m.y,
                s.position_m.z
            );
            next_report += Duration::from_secs(1);
        }
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
    Ok(ExitCode::SUCCESS)
}
