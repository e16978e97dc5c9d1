//! `teleop list` and `teleop echo` (issue 17): what is alive on a network,
//! from liveliness, and what travels on a key expression, decoded (and
//! verified, given a key).

use anyhow::{Context, Result};
use clap::Args;
use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};
use teleop_live::auth::{load_key, signing_time};
use teleop_live::session::{open_session_with, NodeRole, SessionArgs};
use teleop_protocol::keys::{self, Alive, Ros2Topic};
use teleop_protocol::{decode, Decoded, Message, Verifier};

fn duration_s(text: &str) -> Result<f64, String> {
    teleop_netsim::parse_duration_s(text).map_err(|e| e.to_string())
}

#[derive(Debug, Args)]
pub struct ListArgs {
    /// How long to wait for the network's answers.
    #[arg(long, default_value = "1s", value_parser = duration_s, value_name = "DURATION")]
    pub wait: f64,
    /// One JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Where to look (default: the ground network, tcp/127.0.0.1:7450).
    #[command(flatten)]
    pub session: SessionArgs,
}

#[derive(Debug, Args)]
pub struct EchoArgs {
    /// Key expression to watch, e.g. `teleop/v/1/state` or `'teleop/**'`.
    pub key_expr: String,
    /// Verify each packet's signature with this key file (the fleet key, or
    /// a vehicle's for its own traffic); without it signatures are shown,
    /// not checked.
    #[arg(long, value_name = "PATH")]
    pub key: Option<PathBuf>,
    /// One JSON object per packet.
    #[arg(long)]
    pub json: bool,
    /// Stop after this many packets.
    #[arg(long, value_name = "N")]
    pub count: Option<u64>,
    /// Stop after this long (default: until Ctrl-C).
    #[arg(long, value_parser = duration_s, value_name = "DURATION")]
    pub duration: Option<f64>,
    /// Where to listen (default: the ground network, tcp/127.0.0.1:7450).
    #[command(flatten)]
    pub session: SessionArgs,
}

/// Waits `seconds` (finite, non-negative) or forever.
async fn sleep_s(seconds: Option<f64>) {
    match seconds.and_then(|s| Duration::try_from_secs_f64(s.max(0.0)).ok()) {
        Some(d) => tokio::time::sleep(d).await,
        None => std::future::pending().await,
    }
}

/// `teleop list`: the vehicles, grounds and relays whose liveliness tokens
/// this network sees (a relay mirrors its vehicles' to the ground side).
pub fn list(args: ListArgs) -> Result<ExitCode> {
    let config = args.session.to_config().or_role_default(NodeRole::Observer);
    let wait = Duration::try_from_secs_f64(args.wait.max(0.0)).context("--wait")?;
    let alive = teleop_live::runtime()?.block_on(async move {
        let session = open_session_with(&config).await?;
        let started = Instant::now();
        let mut alive = BTreeSet::new();
        let mut foreign = BTreeSet::new();
        // Ask again until `wait` is over: the session meets its peers (and
        // their tokens arrive) only some time after it opens.
        loop {
            let replies = session
                .liveliness()
                .get(keys::all_alive_key())
                .timeout(wait.min(Duration::from_millis(500)).max(Duration::from_millis(50)))
                .await
                .map_err(|e| anyhow::anyhow!("liveliness query: {e}"))?;
            while let Ok(reply) = replies.recv_async().await {
                if let Ok(sample) = reply.result() {
                    let key = sample.key_expr().as_str();
                    match keys::parse_alive_key(key) {
                        Some(node) => alive.insert(node),
                        None => foreign.insert(key.to_string()),
                    };
                }
            }
            if started.elapsed() >= wait {
                break;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        session.close().await.map_err(|e| anyhow::anyhow!("closing the session: {e}"))?;
        anyhow::Ok((alive, foreign))
    })?;
    let (alive, foreign) = alive;
    let vehicles: Vec<u32> =
        alive.iter().filter_map(|a| if let Alive::Vehicle(id) = a { Some(*id) } else { None }).collect();
    let names = |pick: fn(&Alive) -> Option<&String>| -> Vec<String> {
        alive.iter().filter_map(pick).cloned().collect()
    };
    let grounds = names(|a| if let Alive::Ground(n) = a { Some(n) } else { None });
    let relays = names(|a| if let Alive::Relay(n) = a { Some(n) } else { None });
    if args.json {
        let value = serde_json::json!({
            "vehicles": vehicles,
            "grounds": grounds,
            "relays": relays,
            "other_tokens": foreign,
        });
        println!("{value}");
    } else {
        let join = |v: Vec<String>| if v.is_empty() { "none".to_string() } else { v.join(", ") };
        println!("vehicles: {}", join(vehicles.iter().map(u32::to_string).collect()));
        println!("grounds:  {}", join(grounds));
        println!("relays:   {}", join(relays));
        if !foreign.is_empty() {
            println!("other tokens under teleop/alive: {}", join(foreign.into_iter().collect()));
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `teleop echo KEY_EXPR`: every packet on the key expression, decoded.
pub fn echo(args: EchoArgs) -> Result<ExitCode> {
    let config = args.session.to_config().or_role_default(NodeRole::Observer);
    // Streams already running when echo starts are heard mid-stream: no
    // "signed before start" rule here, only the tag, the clock and replays.
    let mut verifier = match &args.key {
        Some(path) => Some(Verifier::new(load_key(path)?, true)),
        None => None,
    };
    let (count, json, key_expr, duration) = (args.count, args.json, args.key_expr.clone(), args.duration);
    let (seen, refused) = teleop_live::runtime()?.block_on(async move {
        let session = open_session_with(&config).await?;
        let subscriber = session
            .declare_subscriber(key_expr.as_str())
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to {key_expr}: {e}"))?;
        let (mut seen, mut refused) = (0u64, 0u64);
        let stop = sleep_s(duration);
        tokio::pin!(stop);
        while count.is_none_or(|n| seen < n) {
            let sample = tokio::select! {
                sample = subscriber.recv_async() => match sample {
                    Ok(sample) => sample,
                    Err(_) => break,
                },
                _ = &mut stop => break,
                signal = tokio::signal::ctrl_c() => {
                    signal.context("waiting for Ctrl-C")?;
                    break;
                }
            };
            seen += 1;
            let bytes = sample.payload().to_bytes();
            if let Some((id, topic)) = keys::parse_ros2_key(sample.key_expr().as_str()) {
                // A ROS 2 topic of `ground.ros2`: CDR, unsigned by nature.
                let (line, ok) = describe_ros2(sample.key_expr().as_str(), id, topic, &bytes, json);
                refused += u64::from(!ok);
                println!("{line}");
                continue;
            }
            if let Some(verifier) = verifier.as_mut() {
                verifier.set_now(signing_time());
            }
            let checked = verifier.is_some();
            let decoded = decode(&bytes, verifier.as_mut());
            refused += u64::from(decoded.is_err());
            let line = describe(sample.key_expr().as_str(), bytes.len(), checked, &decoded, json);
            println!("{line}");
        }
        session.close().await.map_err(|e| anyhow::anyhow!("closing the session: {e}"))?;
        anyhow::Ok((seen, refused))
    })?;
    eprintln!("{seen} packets, {refused} refused");
    Ok(ExitCode::SUCCESS)
}

/// One packet as a line: text, or one JSON object.
fn describe(
    key: &str,
    len: usize,
    checked: bool,
    decoded: &Result<Decoded, teleop_protocol::DecodeError>,
    json: bool,
) -> String {
    match decoded {
        Ok(d) => {
            let (kind, body) = message_json(&d.envelope.message);
            let signature = d.signature.map(|s| (s.link_id, s.timestamp));
            if json {
                serde_json::json!({
                    "key": key,
                    "kind": kind,
                    "vehicle_id": d.envelope.vehicle_id,
                    "signed": signature.is_some(),
                    "link_id": signature.map(|s| s.0),
                    "verified": checked.then_some(true),
                    "message": body,
                })
                .to_string()
            } else {
                let sig = match (signature, checked) {
                    (Some((link, _)), true) => format!("signed by link {link}, verified"),
                    (Some((link, _)), false) => format!("signed by link {link}, not checked"),
                    (None, _) => "unsigned".to_string(),
                };
                format!("{key} {kind} vehicle {} ({sig}): {body}", d.envelope.vehicle_id)
            }
        }
        Err(error) => {
            if json {
                serde_json::json!({ "key": key, "bytes": len, "verified": checked.then_some(false), "error": error.to_string() })
                    .to_string()
            } else {
                format!("{key} refused ({len} bytes): {error}")
            }
        }
    }
}

/// One ROS 2 sample (`teleop/v{id}/...`, [`teleop_protocol::ros2`]) as a
/// line, and whether it decoded.
fn describe_ros2(key: &str, id: u32, topic: Ros2Topic, bytes: &[u8], json: bool) -> (String, bool) {
    use teleop_protocol::ros2::{self, Odometry, PoseStamped};
    let body = match topic {
        Ros2Topic::Odometry | Ros2Topic::PredictedOdometry => {
            ros2::decode::<Odometry>(bytes).map(|m| serde_json::to_value(m).unwrap_or_default())
        }
        Ros2Topic::Reference | Ros2Topic::Setpoint => {
            ros2::decode::<PoseStamped>(bytes).map(|m| serde_json::to_value(m).unwrap_or_default())
        }
    };
    let type_name = topic.type_name();
    let line = match (&body, json) {
        (Ok(message), true) => serde_json::json!({
            "key": key, "kind": "Ros2", "type": type_name, "vehicle_id": id, "signed": false, "message": message,
        })
        .to_string(),
        (Ok(message), false) => format!("{key} {type_name} vehicle {id} (ROS 2, unsigned): {message}"),
        (Err(error), true) => {
            serde_json::json!({ "key": key, "type": type_name, "bytes": bytes.len(), "error": error.to_string() })
                .to_string()
        }
        (Err(error), false) => format!("{key} refused ({} bytes): not a {type_name}: {error}", bytes.len()),
    };
    (line, body.is_ok())
}

/// The kind's name and the message's fields as JSON.
fn message_json(message: &Message) -> (String, serde_json::Value) {
    let to = |v: serde_json::Result<serde_json::Value>| v.unwrap_or(serde_json::Value::Null);
    let body = match message {
        Message::Info(m) => to(serde_json::to_value(m)),
        Message::State(m) => to(serde_json::to_value(m)),
        Message::Command(m) => to(serde_json::to_value(m)),
        Message::Ping(m) => to(serde_json::to_value(m)),
        Message::Pong(m) => to(serde_json::to_value(m)),
        Message::LinkStats(m) => to(serde_json::to_value(m)),
        Message::Setpoint(m) => to(serde_json::to_value(m)),
        Message::Truth(m) => to(serde_json::to_value(m)),
        Message::GroundRecord(m) => to(serde_json::to_value(m)),
    };
    (format!("{:?}", message.kind()), body)
}
