//! `teleop pilot --id N`: fly one vehicle by hand (issue 7). Keys move the
//! vehicle's setpoint (relative to its heading), change its height and
//! heading; the screen shows the vehicle's mode, position and the link's
//! delay. The ground station takes the setpoints on `teleop/v/{id}/setpoint`
//! and flies the vehicle there with its predictor and controller.

use anyhow::{bail, Context, Result};
use clap::Args;
use std::io::Write;
use std::process::ExitCode;
use std::time::{Duration, Instant};
use teleop_live::auth::{AuthArgs, LinkAuth};
use teleop_live::session::{open_session_with, NodeRole, SessionArgs};
use teleop_protocol::keys::{self, Topic};
use teleop_protocol::{decode, Message, PilotRequest, Setpoint, StatsSource, VehicleMode};

/// Link id pilots sign setpoints with.
pub const PILOT_LINK_ID: u8 = 3;
/// Setpoints are repeated this often, so a restarted ground gets them too.
const REPEAT: Duration = Duration::from_millis(500);

#[derive(Debug, Args)]
pub struct PilotArgs {
    /// Vehicle id to fly.
    #[arg(long)]
    pub id: u32,
    /// Horizontal and vertical step per key press, metres.
    #[arg(long, default_value_t = 0.25)]
    pub step_m: f64,
    /// Heading step per key press, degrees.
    #[arg(long, default_value_t = 15.0)]
    pub yaw_step_deg: f64,
    /// Send this one setpoint, `X,Y,Z,YAW_DEG` (world frame, metres and
    /// degrees), for a second and exit: no terminal needed (scripts, tests).
    #[arg(long, value_name = "X,Y,Z,YAW_DEG")]
    pub once: Option<String>,
    /// Ask the ground to arm the vehicle with the first setpoint (with
    /// `--once`: arm and fly there).
    #[arg(long)]
    pub arm: bool,
    #[command(flatten)]
    pub session: SessionArgs,
    #[command(flatten)]
    pub auth: AuthArgs,
}

/// What a key does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PilotKey {
    Forward,
    Back,
    Left,
    Right,
    Up,
    Down,
    YawLeft,
    YawRight,
    /// Ask the ground to arm the vehicle.
    Arm,
    /// Ask the ground to disarm the vehicle (motors off at once).
    Disarm,
    Quit,
}

impl PilotKey {
    /// w/s forward/back, a/d left/right, r/f up/down, q/e heading left/right,
    /// p arms, o disarms, Esc or x quits.
    pub fn from_char(c: char) -> Option<PilotKey> {
        Some(match c.to_ascii_lowercase() {
            'w' => PilotKey::Forward,
            's' => PilotKey::Back,
            'a' => PilotKey::Left,
            'd' => PilotKey::Right,
            'r' => PilotKey::Up,
            'f' => PilotKey::Down,
            'q' => PilotKey::YawLeft,
            'e' => PilotKey::YawRight,
            'p' => PilotKey::Arm,
            'o' => PilotKey::Disarm,
            'x' | '\u{1b}' => PilotKey::Quit,
            _ => return None,
        })
    }
}

/// The pilot's setpoint and what keys do to it (no I/O).
#[derive(Debug, Clone, PartialEq)]
pub struct PilotCore {
    pub setpoint: Setpoint,
    step_m: f64,
    yaw_step_rad: f64,
}

impl PilotCore {
    /// `first_seq` should exceed any sequence an earlier pilot sent (the
    /// ground ignores older ones): the caller derives it from the wall clock.
    pub fn new(
        first_seq: u64,
        position_m: [f64; 3],
        yaw_rad: f64,
        step_m: f64,
        yaw_step_rad: f64,
    ) -> PilotCore {
        PilotCore {
            setpoint: Setpoint { seq: first_seq, position_m, yaw_rad, request: PilotRequest::None },
            step_m,
            yaw_step_rad,
        }
    }

    /// Applies a key; true if the setpoint changed (its sequence advances).
    pub fn on_key(&mut self, key: PilotKey) -> bool {
        let (s, c) = self.setpoint.yaw_rad.sin_cos();
        let step = self.step_m;
        let p = &mut self.setpoint.position_m;
        // A request goes with one setpoint; the next key clears it.
        self.setpoint.request = PilotRequest::None;
        match key {
            PilotKey::Forward => (p[0], p[1]) = (p[0] + step * c, p[1] + step * s),
            PilotKey::Back => (p[0], p[1]) = (p[0] - step * c, p[1] - step * s),
            PilotKey::Left => (p[0], p[1]) = (p[0] - step * s, p[1] + step * c),
            PilotKey::Right => (p[0], p[1]) = (p[0] + step * s, p[1] - step * c),
            PilotKey::Up => p[2] += step,
            PilotKey::Down => p[2] = (p[2] - step).max(0.0),
            PilotKey::YawLeft => self.setpoint.yaw_rad = wrap(self.setpoint.yaw_rad + self.yaw_step_rad),
            PilotKey::YawRight => self.setpoint.yaw_rad = wrap(self.setpoint.yaw_rad - self.yaw_step_rad),
            PilotKey::Arm => self.setpoint.request = PilotRequest::Arm,
            PilotKey::Disarm => self.setpoint.request = PilotRequest::Disarm,
            PilotKey::Quit => return false,
        }
        self.setpoint.seq += 1;
        true
    }
}

fn wrap(angle: f64) -> f64 {
    teleop_vehicle::frames::wrap_angle_rad(angle)
}

/// `X,Y,Z,YAW_DEG`.
fn parse_once(text: &str) -> Result<([f64; 3], f64)> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| v.trim().parse::<f64>().with_context(|| format!("--once {text}: `{v}` is not a number")))
        .collect::<Result<_>>()?;
    let [x, y, z, yaw_deg] = values[..] else {
        bail!("--once {text}: expected X,Y,Z,YAW_DEG (four numbers)")
    };
    if !values.iter().all(|v| v.is_finite()) {
        bail!("--once {text}: values must be finite");
    }
    Ok(([x, y, z], yaw_deg.to_radians()))
}

fn first_seq() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(1, |d| d.as_millis() as u64)
}

pub fn pilot(args: PilotArgs) -> Result<ExitCode> {
    let key = args.auth.key()?;
    let once = args.once.as_deref().map(parse_once).transpose()?;
    // On the ground's network, with the pilot's own certificate.
    let session_config = args.session.to_config().or_role_default(NodeRole::Pilot);
    let runtime = teleop_live::runtime()?;
    runtime.block_on(async move {
        let session = open_session_with(&session_config).await?;
        let zerr = |e: zenoh::Error| anyhow::anyhow!("{e}");
        let publisher = session.declare_publisher(keys::vehicle_key(args.id, Topic::Setpoint)).await.map_err(zerr)?;
        let states = session.declare_subscriber(keys::vehicle_key(args.id, Topic::State)).await.map_err(zerr)?;
        let stats = session.declare_subscriber(keys::netsim_stats_key("*")).await.map_err(zerr)?;
        // Signs the setpoints, and verifies the states it shows: a spoofed
        // (unsigned or wrongly signed) state never seeds the setpoint.
        let mut auth = LinkAuth::new(key, PILOT_LINK_ID);
        let send = |auth: &mut LinkAuth, setpoint: Setpoint| -> Result<Vec<u8>> {
            Ok(auth.encode(args.id, Message::Setpoint(setpoint))?.to_vec())
        };
        let request = if args.arm { PilotRequest::Arm } else { PilotRequest::None };
        if let Some((position_m, yaw_rad)) = once {
            let setpoint = Setpoint { seq: first_seq(), position_m, yaw_rad, request };
            let bytes = send(&mut auth, setpoint)?;
            // A few copies over a second: zenoh routes may still be forming.
            for _ in 0..5 {
                publisher.put(bytes.clone()).await.map_err(zerr)?;
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            println!("sent setpoint {position_m:?}, yaw {:.1} deg, to vehicle {}", yaw_rad.to_degrees(), args.id);
            return Ok(ExitCode::SUCCESS);
        }

        // Start from where the vehicle is.
        println!("waiting for vehicle {}'s state...", args.id);
        let first = loop {
            let sample = states.recv_async().await.map_err(zerr)?;
            if let Some(d) = auth.decode(&sample.payload().to_bytes()) {
                if let (Message::State(s), true) = (d.envelope.message, d.envelope.vehicle_id == args.id) {
                    break s;
                }
            }
        };
        let yaw = teleop_vehicle::frames::euler_zyx_from_world_from_body(
            &teleop_vehicle::frames::world_from_body_from_wxyz(&first.world_from_body_wxyz),
        )
        .z;
        let mut core = PilotCore::new(first_seq(), first.position_m, yaw, args.step_m, args.yaw_step_deg.to_radians());
        core.setpoint.request = request;
        let _raw = RawMode::enter()?;
        let mut out = std::io::stdout();
        let (mut mode, mut position) = (first.mode, first.position_m);
        let (mut forward_ms, mut backward_ms) = (None, None);
        let mut last_sent = Instant::now() - REPEAT;
        loop {
            if crossterm::event::poll(Duration::from_millis(50))? {
                if let crossterm::event::Event::Key(event) = crossterm::event::read()? {
                    use crossterm::event::{KeyCode, KeyEventKind, KeyModifiers};
                    if event.kind != KeyEventKind::Press {
                        continue;
                    }
                    let key = match event.code {
                        KeyCode::Char('c') if event.modifiers.contains(KeyModifiers::CONTROL) => Some(PilotKey::Quit),
                        KeyCode::Char(c) => PilotKey::from_char(c),
                        KeyCode::Esc => Some(PilotKey::Quit),
                        KeyCode::Up => Some(PilotKey::Forward),
                        KeyCode::Down => Some(PilotKey::Back),
                        KeyCode::Left => Some(PilotKey::Left),
                        KeyCode::Right => Some(PilotKey::Right),
                        _ => None,
                    };
                    match key {
                        Some(PilotKey::Quit) => break,
                        Some(key) if core.on_key(key) => last_sent = Instant::now() - REPEAT,
                        _ => {}
                    }
                }
            }
            if last_sent.elapsed() >= REPEAT {
                publisher.put(send(&mut auth, core.setpoint)?).await.map_err(zerr)?;
                last_sent = Instant::now();
            }
            for sample in states.drain() {
                if let Some(d) = auth.decode(&sample.payload().to_bytes()) {
                    if let (Message::State(s), true) = (d.envelope.message, d.envelope.vehicle_id == args.id) {
                        (mode, position) = (s.mode, s.position_m);
                    }
                }
            }
            for sample in stats.drain() {
                if let Ok(d) = decode(&sample.payload().to_bytes(), None) {
                    if let Message::LinkStats(l) = d.envelope.message {
                        let ms = Some(l.delay_p50.as_secs_f64() * 1e3);
                        match l.source {
                            StatsSource::NetsimForward => forward_ms = ms,
                            StatsSource::NetsimBackward => backward_ms = ms,
                            _ => {}
                        }
                    }
                }
            }
            let fmt_ms = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{v:.0} ms"));
            let p = core.setpoint.position_m;
            write!(
                out,
                "\r\x1b[2Kvehicle {} {:<8} at [{:6.2} {:6.2} {:6.2}]  setpoint [{:6.2} {:6.2} {:6.2}] yaw {:5.0} deg  link {} / {}   (wasd move, r/f height, q/e heading, p arm, o disarm, x quit)",
                args.id,
                mode_name(mode),
                position[0],
                position[1],
                position[2],
                p[0],
                p[1],
                p[2],
                core.setpoint.yaw_rad.to_degrees(),
                fmt_ms(forward_ms),
                fmt_ms(backward_ms),
            )?;
            out.flush()?;
        }
        writeln!(out)?;
        Ok(ExitCode::SUCCESS)
    })
}

fn mode_name(mode: VehicleMode) -> &'static str {
    match mode {
        VehicleMode::Idle => "idle",
        VehicleMode::Remote => "remote",
        VehicleMode::Failsafe => "FAILSAFE",
        VehicleMode::Disarmed => "disarmed",
    }
}

/// Raw terminal mode for the life of the value (restored on drop, panics
/// included).
struct RawMode;

impl RawMode {
    fn enter() -> Result<RawMode> {
        crossterm::terminal::enable_raw_mode()
            .context("the pilot needs a terminal (use --once without one)")?;
        Ok(RawMode)
    }
}

impl Drop for RawMode {
    fn drop(&mut self) {
        let _ = crossterm::terminal::disable_raw_mode();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_move_the_setpoint_relative_to_the_heading() {
        let yaw = std::f64::consts::FRAC_PI_2; // facing +y
        let mut core = PilotCore::new(10, [0.0, 0.0, 1.0], yaw, 0.5, 0.1);
        assert!(core.on_key(PilotKey::Forward));
        let p = core.setpoint.position_m;
        assert!((p[0]).abs() < 1e-12 && (p[1] - 0.5).abs() < 1e-12, "{p:?}");
        core.on_key(PilotKey::Left); // left of +y is -x
        assert!((core.setpoint.position_m[0] + 0.5).abs() < 1e-12);
        core.on_key(PilotKey::Up);
        assert!((core.setpoint.position_m[2] - 1.5).abs() < 1e-12);
        for _ in 0..10 {
            core.on_key(PilotKey::Down);
        }
        assert_eq!(core.setpoint.position_m[2], 0.0, "never below the ground");
        core.on_key(PilotKey::YawLeft);
        assert!((core.setpoint.yaw_rad - (yaw + 0.1)).abs() < 1e-12);
        assert_eq!(core.setpoint.seq, 10 + 14, "every change advances the sequence");
        assert!(!core.on_key(PilotKey::Quit));
        assert_eq!(PilotKey::from_char('W'), Some(PilotKey::Forward));
        assert_eq!(PilotKey::from_char('z'), None);
        // Arm and disarm go with one setpoint each; the next key clears them.
        assert!(core.on_key(PilotKey::from_char('p').unwrap()));
        assert_eq!(core.setpoint.request, PilotRequest::Arm);
        core.on_key(PilotKey::Up);
        assert_eq!(core.setpoint.request, PilotRequest::None);
        core.on_key(PilotKey::from_char('o').unwrap());
        assert_eq!(core.setpoint.request, PilotRequest::Disarm);
    }

    #[test]
    fn once_values_are_checked() {
        assert_eq!(parse_once("1, 2, 3, 90").unwrap().0, [1.0, 2.0, 3.0]);
        assert!(parse_once("1,2,3").is_err());
        assert!(parse_once("1,2,x,0").is_err());
        assert!(parse_once("1,2,inf,0").is_err());
    }
}
