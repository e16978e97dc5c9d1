//! `teleop netsim`: the netsim relay as its own process (SPEC section 2),
//! between the ground network and the vehicle network, until Ctrl-C (or,
//! with `--stop-on-stdin-close`, until its orchestrator goes).

use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;
use teleop_live::orchestrator::{never_gone, orchestrator_gone, watch_stdin_close};
use teleop_live::relay::{load_netsim_config, DirectionStats, Relay, RelayConfig};
use teleop_live::session::{
    open_session_with, NodeRole, SessionConfig, SessionMode, TlsSource, UserPassword, UserPasswordArgs,
};
use teleop_netsim::{
    parse_duration_s, parse_probability, parse_rate_bytes_per_s, Distribution, LinkConfig, LossConfig,
    LossModel, NetsimConfig,
};

fn duration_s(text: &str) -> Result<f64, String> {
    parse_duration_s(text).map_err(|e| e.to_string())
}
fn probability(text: &str) -> Result<f64, String> {
    parse_probability(text).map_err(|e| e.to_string())
}
fn rate_bytes_per_s(text: &str) -> Result<f64, String> {
    parse_rate_bytes_per_s(text).map_err(|e| e.to_string())
}
fn distribution(text: &str) -> Result<Distribution, String> {
    text.parse()
}

/// Impairments of one direction given on the command line; each `Some`
/// replaces that field of the configuration file's link.
#[derive(Debug, Clone, Default, PartialEq)]
struct LinkFlags {
    delay_s: Option<f64>,
    jitter_s: Option<f64>,
    distribution: Option<Distribution>,
    loss: Option<f64>,
    duplicate: Option<f64>,
    reorder: Option<f64>,
    rate_bytes_per_s: Option<f64>,
}

impl LinkFlags {
    fn apply(&self, link: &mut LinkConfig) {
        if let Some(v) = self.delay_s {
            link.delay_s = v;
        }
        if let Some(v) = self.jitter_s {
            link.jitter_s = v;
        }
        if let Some(v) = self.distribution {
            link.distribution = v;
        }
        if let Some(p) = self.loss {
            link.loss = LossConfig { model: LossModel::Bernoulli, p, ..LossConfig::default() };
        }
        if let Some(v) = self.duplicate {
            link.duplicate = v;
        }
        if let Some(v) = self.reorder {
            link.reorder = v;
        }
        if let Some(v) = self.rate_bytes_per_s {
            link.rate_bytes_per_s = v;
        }
    }
}

/// Run the netsim relay between a ground-side and a vehicle-side zenoh
/// network until Ctrl-C, then print its final statistics.
///
/// The link comes from --config (the TOML of a scenario's [netsim] section:
/// [forward] and [backward] tables), then the flags below override it: the
/// plain forms apply to both directions, the --forward-*/--backward-* forms
/// to one and win over the plain ones. Durations take s/ms/us/ns,
/// probabilities 0.01 or 1%, rates tc units (8mbit, 1mbps) or bytes/s.
///
/// Default sessions: the ground side listens on tcp/127.0.0.1:7450 and the
/// vehicle side on tcp/127.0.0.1:7451 (ground nodes and vehicles connect
/// there), no multicast.
#[derive(Debug, Args)]
pub struct NetsimArgs {
    /// Link configuration TOML ([forward]/[backward] tables, as a scenario's
    /// [netsim] section). Default: perfect links.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Seed of the impairment draws (the backward line's is derived from it).
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub seed: u64,
    /// Relay name: statistics go to teleop/netsim/NAME/stats.
    #[arg(long, default_value = "netsim")]
    pub name: String,
    /// How often to log and publish link statistics.
    #[arg(long, default_value = "1s", value_parser = duration_s, value_name = "DURATION")]
    pub stats_interval: f64,
    /// Largest payload relayed, bytes; larger ones are dropped on receipt
    /// and counted (`rejected` in the published statistics). Default: the
    /// largest packet teleop sends (1056).
    #[arg(long, value_name = "BYTES")]
    pub max_payload: Option<usize>,
    /// Most vehicle liveliness tokens mirrored to the ground side at once;
    /// further ones are refused and counted. Default 1024.
    #[arg(long, value_name = "N")]
    pub max_mirrored_tokens: Option<usize>,
    /// Real-time (FIFO) priority of the two delivery threads, 1 to 99, so
    /// that their timed waits wake on time under load; 0 for normal
    /// scheduling. Needs CAP_SYS_NICE (root has it) or an rtprio limit;
    /// refused, they run at normal priority and log a warning.
    #[arg(long, value_name = "LEVEL", default_value_t = teleop_live::sched::LoopPriority::DEFAULT_LEVEL,
          value_parser = clap::value_parser!(u8).range(0..=99))]
    pub delivery_priority: u8,
    /// Also stop when stdin closes (for an orchestrator: `teleop run
    /// --spawn` keeps it open while it lives).
    #[arg(long)]
    pub stop_on_stdin_close: bool,

    /// Base one-way delay, both directions (netem delay).
    #[arg(long, value_parser = duration_s, value_name = "DURATION", help_heading = "Link (both directions)")]
    pub delay: Option<f64>,
    /// Jitter scale, both directions (uniform: half-width; normal: std dev).
    #[arg(long, value_parser = duration_s, value_name = "DURATION", help_heading = "Link (both directions)")]
    pub jitter: Option<f64>,
    /// Jitter shape: uniform, normal, pareto, pareto-normal (empirical needs
    /// table_path in --config).
    #[arg(long, value_parser = distribution, value_name = "SHAPE", help_heading = "Link (both directions)")]
    pub distribution: Option<Distribution>,
    /// Bernoulli loss probability, both directions (bursty Gilbert-Elliott
    /// loss: in --config).
    #[arg(long, value_parser = probability, value_name = "P", help_heading = "Link (both directions)")]
    pub loss: Option<f64>,
    /// Duplication probability, both directions.
    #[arg(long, value_parser = probability, value_name = "P", help_heading = "Link (both directions)")]
    pub duplicate: Option<f64>,
    /// Reorder probability (sent without delay), both directions.
    #[arg(long, value_parser = probability, value_name = "P", help_heading = "Link (both directions)")]
    pub reorder: Option<f64>,
    /// Bottleneck rate, both directions; 0 = unlimited.
    #[arg(long, value_parser = rate_bytes_per_s, value_name = "RATE", help_heading = "Link (both directions)")]
    pub rate: Option<f64>,

    /// Forward (ground to vehicle) delay.
    #[arg(long, value_parser = duration_s, value_name = "DURATION", help_heading = "Forward link only")]
    pub forward_delay: Option<f64>,
    /// Forward jitter.
    #[arg(long, value_parser = duration_s, value_name = "DURATION", help_heading = "Forward link only")]
    pub forward_jitter: Option<f64>,
    /// Forward jitter shape.
    #[arg(long, value_parser = distribution, value_name = "SHAPE", help_heading = "Forward link only")]
    pub forward_distribution: Option<Distribution>,
    /// Forward Bernoulli loss probability.
    #[arg(long, value_parser = probability, value_name = "P", help_heading = "Forward link only")]
    pub forward_loss: Option<f64>,
    /// Forward duplication probability.
    #[arg(long, value_parser = probability, value_name = "P", help_heading = "Forward link only")]
    pub forward_duplicate: Option<f64>,
    /// Forward reorder probability.
    #[arg(long, value_parser = probability, value_name = "P", help_heading = "Forward link only")]
    pub forward_reorder: Option<f64>,
    /// Forward bottleneck rate.
    #[arg(long, value_parser = rate_bytes_per_s, value_name = "RATE", help_heading = "Forward link only")]
    pub forward_rate: Option<f64>,

    /// Backward (vehicle to ground) delay.
    #[arg(long, value_parser = duration_s, value_name = "DURATION", help_heading = "Backward link only")]
    pub backward_delay: Option<f64>,
    /// Backward jitter.
    #[arg(long, value_parser = duration_s, value_name = "DURATION", help_heading = "Backward link only")]
    pub backward_jitter: Option<f64>,
    /// Backward jitter shape.
    #[arg(long, value_parser = distribution, value_name = "SHAPE", help_heading = "Backward link only")]
    pub backward_distribution: Option<Distribution>,
    /// Backward Bernoulli loss probability.
    #[arg(long, value_parser = probability, value_name = "P", help_heading = "Backward link only")]
    pub backward_loss: Option<f64>,
    /// Backward duplication probability.
    #[arg(long, value_parser = probability, value_name = "P", help_heading = "Backward link only")]
    pub backward_duplicate: Option<f64>,
    /// Backward reorder probability.
    #[arg(long, value_parser = probability, value_name = "P", help_heading = "Backward link only")]
    pub backward_reorder: Option<f64>,
    /// Backward bottleneck rate.
    #[arg(long, value_parser = rate_bytes_per_s, value_name = "RATE", help_heading = "Backward link only")]
    pub backward_rate: Option<f64>,

    #[command(flatten)]
    pub ground: GroundSessionArgs,
    #[command(flatten)]
    pub vehicle: VehicleSessionArgs,

    /// TLS with mutual authentication on both sides, from a `teleop certs`
    /// directory: the default endpoints become quic/..., only nodes holding
    /// a certificate of the same CA can join either network, and each side
    /// applies the fleet's access control (`teleop acl`).
    #[arg(long, value_name = "DIR", help_heading = "Both sessions")]
    pub tls_dir: Option<PathBuf>,
    /// The relay's certificate in --tls-dir. Default: relay.
    #[arg(long, value_name = "NAME", requires = "tls_dir", help_heading = "Both sessions")]
    pub tls_name: Option<String>,
    /// zenoh user/password authentication on both sessions.
    #[command(flatten, next_help_heading = "Both sessions")]
    pub user_password: UserPasswordArgs,
}

/// The relay's ground-side session (the `SessionArgs` flags, prefixed).
#[derive(Debug, Clone, Args)]
#[command(next_help_heading = "Ground-side session")]
pub struct GroundSessionArgs {
    /// zenoh mode: peer, client or router. Default: peer (or the file's).
    #[arg(id = "ground_mode", long = "ground-mode", value_enum, value_name = "MODE")]
    pub mode: Option<SessionMode>,
    /// Listen endpoint; repeatable. Default: tcp/127.0.0.1:7450 (when no
    /// endpoint and no file is given).
    #[arg(id = "ground_listen", long = "ground-listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Connect endpoint; repeatable.
    #[arg(id = "ground_connect", long = "ground-connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// zenoh JSON5 configuration file (the flags override it).
    #[arg(id = "ground_zenoh_config", long = "ground-zenoh-config", value_name = "PATH")]
    pub zenoh_config: Option<PathBuf>,
    /// Multicast scouting on the ground side. Default off.
    #[arg(id = "ground_multicast", long = "ground-multicast")]
    pub multicast: bool,
}

/// The relay's vehicle-side session (the `SessionArgs` flags, prefixed).
#[derive(Debug, Clone, Args)]
#[command(next_help_heading = "Vehicle-side session")]
pub struct VehicleSessionArgs {
    /// zenoh mode: peer, client or router. Default: peer (or the file's).
    #[arg(id = "vehicle_mode", long = "vehicle-mode", value_enum, value_name = "MODE")]
    pub mode: Option<SessionMode>,
    /// Listen endpoint; repeatable. Default: tcp/127.0.0.1:7451 (when no
    /// endpoint and no file is given).
    #[arg(id = "vehicle_listen", long = "vehicle-listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Connect endpoint; repeatable.
    #[arg(id = "vehicle_connect", long = "vehicle-connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// zenoh JSON5 configuration file (the flags override it).
    #[arg(id = "vehicle_zenoh_config", long = "vehicle-zenoh-config", value_name = "PATH")]
    pub zenoh_config: Option<PathBuf>,
    /// Multicast scouting on the vehicle side. Default off.
    #[arg(id = "vehicle_multicast", long = "vehicle-multicast")]
    pub multicast: bool,
}

/// The one conversion of either prefixed group into a [`SessionConfig`].
macro_rules! side_config {
    ($side:expr, $tls:expr, $user_password:expr, $role:expr) => {
        SessionConfig {
            mode: $side.mode,
            listen: $side.listen.clone(),
            connect: $side.connect.clone(),
            zenoh_config: $side.zenoh_config.clone(),
            multicast: $side.multicast,
            tls: $tls,
            user_password: $user_password,
            no_listener: false,
        }
        .or_role_default($role)
    };
}

impl GroundSessionArgs {
    pub fn to_config(&self, tls: Option<TlsSource>, user_password: Option<UserPassword>) -> SessionConfig {
        side_config!(self, tls, user_password, NodeRole::NetsimGroundSide)
    }
}

impl VehicleSessionArgs {
    pub fn to_config(&self, tls: Option<TlsSource>, user_password: Option<UserPassword>) -> SessionConfig {
        side_config!(self, tls, user_password, NodeRole::NetsimVehicleSide)
    }
}

impl NetsimArgs {
    fn both(&self) -> LinkFlags {
        LinkFlags {
            delay_s: self.delay,
            jitter_s: self.jitter,
            distribution: self.distribution,
            loss: self.loss,
            duplicate: self.duplicate,
            reorder: self.reorder,
            rate_bytes_per_s: self.rate,
        }
    }

    fn forward_only(&self) -> LinkFlags {
        LinkFlags {
            delay_s: self.forward_delay,
            jitter_s: self.forward_jitter,
            distribution: self.forward_distribution,
            loss: self.forward_loss,
            duplicate: self.forward_duplicate,
            reorder: self.forward_reorder,
            rate_bytes_per_s: self.forward_rate,
        }
    }

    fn backward_only(&self) -> LinkFlags {
        LinkFlags {
            delay_s: self.backward_delay,
            jitter_s: self.backward_jitter,
            distribution: self.backward_distribution,
            loss: self.backward_loss,
            duplicate: self.backward_duplicate,
            reorder: self.backward_reorder,
            rate_bytes_per_s: self.backward_rate,
        }
    }

    /// File, then both-direction flags, then one-direction flags; validated
    /// (errors name the field, e.g. `forward.loss.p`).
    pub fn netsim_config(&self) -> Result<NetsimConfig> {
        let mut config = match &self.config {
            Some(path) => load_netsim_config(path)?,
            None => NetsimConfig::default(),
        };
        let both = self.both();
        both.apply(&mut config.forward);
        both.apply(&mut config.backward);
        self.forward_only().apply(&mut config.forward);
        self.backward_only().apply(&mut config.backward);
        config.validate().context("netsim configuration")?;
        Ok(config)
    }

    pub fn relay_config(&self) -> Result<RelayConfig> {
        let defaults = RelayConfig::default();
        let config = RelayConfig {
            name: self.name.clone(),
            seed: self.seed,
            stats_interval_s: self.stats_interval,
            max_payload_bytes: self.max_payload.unwrap_or(defaults.max_payload_bytes),
            max_mirrored_tokens: self.max_mirrored_tokens.unwrap_or(defaults.max_mirrored_tokens),
            delivery_priority: self.delivery_priority,
        };
        config.validate().context("relay configuration")?;
        Ok(config)
    }
}

/// `teleop netsim`.
pub fn netsim(args: NetsimArgs) -> Result<ExitCode> {
    let netsim = args.netsim_config()?;
    let relay_config = args.relay_config()?;
    let tls = args.tls_dir.clone().map(|dir| TlsSource { dir, name: args.tls_name.clone(), role: None });
    let user_password = args.user_password.to_config();
    let ground = args.ground.to_config(tls.clone(), user_password.clone());
    let vehicle = args.vehicle.to_config(tls, user_password);
    let stop_on_stdin_close = args.stop_on_stdin_close;
    let runtime = teleop_live::runtime()?;
    runtime.block_on(async move {
        let ground_session = open_session_with(&ground).await.context("ground-side session")?;
        let vehicle_session = open_session_with(&vehicle).await.context("vehicle-side session")?;
        let relay = Relay::start(ground_session.clone(), vehicle_session.clone(), &netsim, &relay_config)
            .await
            .context("starting the relay")?;
        eprintln!(
            "netsim \"{}\": ground side listen {:?} connect {:?}, vehicle side listen {:?} connect {:?}; \
             forward delay {} s, backward delay {} s; Ctrl-C to stop",
            relay_config.name,
            ground.listen,
            ground.connect,
            vehicle.listen,
            vehicle.connect,
            netsim.forward.delay_s,
            netsim.backward.delay_s
        );
        let gone = if stop_on_stdin_close { watch_stdin_close() } else { never_gone() };
        let mut joined = false;
        tokio::select! {
            signal = tokio::signal::ctrl_c() => signal.context("waiting for Ctrl-C")?,
            _ = orchestrator_gone(gone) => tracing::info!("stdin closed: stopping"),
            _ = relay.networks_joined() => joined = true,
        }
        let stats = relay.stop().await;
        if joined {
            for session in [ground_session, vehicle_session] {
                let _ = tokio::time::timeout(Duration::from_secs(2), session.close()).await;
            }
            anyhow::bail!(
                "refusing to relay: the ground-side and vehicle-side sessions reach each other, so the two \
                 networks are one and every packet would come round again without its delay (both sides on \
                 one zenoh router, or one side connected to the other's listener). Give each side its own \
                 network: the ground's nodes connect only to --ground-listen, the vehicles only to \
                 --vehicle-listen, and no router joins them"
            );
        }
        println!("final statistics:");
        print_direction("forward", &stats.forward);
        print_direction("backward", &stats.backward);
        // Closing cleanly lets peers see the links go at once.
        for session in [ground_session, vehicle_session] {
            let closing = session.close();
            if tokio::time::timeout(Duration::from_secs(2), closing).await.is_err() {
                tracing::warn!("zenoh session close timed out");
            }
        }
        Ok::<_, anyhow::Error>(())
    })?;
    Ok(ExitCode::SUCCESS)
}

fn print_direction(name: &str, stats: &DirectionStats) {
    let link = &stats.link;
    println!(
        "  {name:8} in {} out {} lost {} outage {} dup {} reordered {} queue_drops {} \
         delay p50 {:.3} ms p90 {:.3} ms p99 {:.3} ms max {:.3} ms publish_failures {}",
        link.packets_in,
        link.packets_out,
        link.lost,
        link.outage_drops,
        link.duplicated,
        link.reordered,
        link.queue_drops,
        link.delay_p50.as_secs_f64() * 1e3,
        link.delay_p90.as_secs_f64() * 1e3,
        link.delay_p99.as_secs_f64() * 1e3,
        link.delay_max.as_secs_f64() * 1e3,
        stats.publish_failures
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::{CommandFactory, Parser};

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        args: NetsimArgs,
    }

    fn parse(flags: &[&str]) -> NetsimArgs {
        Cli::try_parse_from(std::iter::once("netsim").chain(flags.iter().copied())).unwrap().args
    }

    #[test]
    fn flags_are_well_formed() {
        Cli::command().debug_assert();
    }

    #[test]
    fn direction_flags_win_over_both_direction_flags() {
        let args =
            parse(&["--delay", "100ms", "--backward-delay", "30ms", "--loss", "1%", "--rate", "8mbit"]);
        let config = args.netsim_config().unwrap();
        assert_eq!(config.forward.delay_s, 0.1);
        assert_eq!(config.backward.delay_s, 0.03);
        assert_eq!(
            config.backward.loss,
            LossConfig { model: LossModel::Bernoulli, p: 0.01, ..LossConfig::default() }
        );
        assert_eq!(config.forward.rate_bytes_per_s, 1e6);
        assert!(Cli::try_parse_from(["netsim", "--forward-loss", "150%"]).is_err());
        // Values the flag parsers accept but the link refuses name the field.
        let args = parse(&["--reorder", "0.5"]);
        let mut fifo = args.netsim_config().unwrap();
        fifo.forward.ordering = teleop_netsim::Ordering::Fifo;
        assert!(fifo.validate().unwrap_err().to_string().starts_with("forward.reorder"));
    }

    #[test]
    fn sessions_default_to_the_two_hub_ports() {
        let args = parse(&[]);
        assert_eq!(args.ground.to_config(None, None).listen, vec!["tcp/127.0.0.1:7450"]);
        assert_eq!(args.vehicle.to_config(None, None).listen, vec!["tcp/127.0.0.1:7451"]);
        let args = parse(&["--ground-connect", "tcp/10.0.0.1:7447", "--ground-mode", "client"]);
        let ground = args.ground.to_config(None, None);
        assert_eq!((ground.mode, ground.listen.len()), (Some(SessionMode::Client), 0));
        assert_eq!(ground.connect, vec!["tcp/10.0.0.1:7447"]);
    }
}
