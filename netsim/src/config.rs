//! Link configuration: one direction ([`LinkConfig`]) and the pair
//! ([`NetsimConfig`]). This schema is, verbatim, the `[netsim.forward]` /
//! `[netsim.backward]` section of scenario TOML files and the netsim relay's
//! own TOML file.
//!
//! ```toml
//! [forward]
//! delay_s = 0.1
//! jitter_s = 0.01
//! distribution = "normal"
//! duplicate = 0.001
//! [forward.loss]
//! model = "gilbert-elliott"
//! p = 0.01
//! r = 0.3
//! ```

use crate::distribution::{Distribution, EmpiricalTable};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// A configuration value that is refused; `field` is the dotted path of the
/// offending field (e.g. `forward.loss.p`), `message` says why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("{field} {message}")]
    Invalid { field: String, message: String },
    /// The TOML text did not parse (the message carries toml's line, column
    /// and the offending key).
    #[error("netsim configuration: {0}")]
    Parse(String),
}

impl ConfigError {
    /// An `Invalid` error for `field` (also used by the relay's own settings).
    pub fn invalid(field: &str, message: impl Into<String>) -> ConfigError {
        ConfigError::Invalid { field: field.to_string(), message: message.into() }
    }

    /// The same error with `prefix.` put in front of the field path (for a
    /// caller that embeds this configuration, e.g. `netsim`).
    pub fn prefixed(self, prefix: &str) -> ConfigError {
        match self {
            ConfigError::Invalid { field, message } => {
                ConfigError::Invalid { field: format!("{prefix}.{field}"), message }
            }
            other => other,
        }
    }
}

/// Which loss process drops packets (netem `loss random` / `loss gemodel`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum LossModel {
    /// Nothing is lost.
    #[default]
    None,
    /// Each packet is lost independently with probability `p`.
    Bernoulli,
    /// netem's `gemodel p r 1-h 1-k`: a two-state Markov chain (Good, Bad).
    GilbertElliott,
}

impl FromStr for LossModel {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(LossModel::None),
            "bernoulli" => Ok(LossModel::Bernoulli),
            "gilbert-elliott" => Ok(LossModel::GilbertElliott),
            other => Err(format!(
                "loss.model must be one of \"none\", \"bernoulli\", \"gilbert-elliott\", \
                 got \"{other}\""
            )),
        }
    }
}

impl TryFrom<String> for LossModel {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

impl From<LossModel> for String {
    fn from(m: LossModel) -> String {
        m.to_string()
    }
}

impl fmt::Display for LossModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            LossModel::None => "none",
            LossModel::Bernoulli => "bernoulli",
            LossModel::GilbertElliott => "gilbert-elliott",
        })
    }
}

/// Loss process parameters (names as netem's). Gilbert-Elliott: in Good a
/// packet is lost with probability `one_minus_k`, in Bad with `one_minus_h`;
/// after each packet the chain moves Good->Bad with probability `p`,
/// Bad->Good with `r`. Stationary loss rate
/// `(r (1-k) + p (1-h)) / (p + r)`; with `1-k = 0`, `1-h = 1` the mean loss
/// burst is `1 / r` packets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LossConfig {
    /// `"none"`, `"bernoulli"` or `"gilbert-elliott"`. Default `"none"`.
    pub model: LossModel,
    /// Bernoulli: loss probability per packet. Gilbert-Elliott: probability
    /// of Good->Bad per packet. In [0, 1], default 0.
    pub p: f64,
    /// Gilbert-Elliott only: probability of Bad->Good per packet, in [0, 1].
    /// Default (absent): `1 - p`, as netem.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub r: Option<f64>,
    /// Gilbert-Elliott only: loss probability in Bad (netem `1-h`), in
    /// [0, 1]. Default 1.
    pub one_minus_h: f64,
    /// Gilbert-Elliott only: loss probability in Good (netem `1-k`), in
    /// [0, 1]. Default 0.
    pub one_minus_k: f64,
}

impl Default for LossConfig {
    fn default() -> Self {
        LossConfig { model: LossModel::None, p: 0.0, r: None, one_minus_h: 1.0, one_minus_k: 0.0 }
    }
}

impl LossConfig {
    /// Bad->Good probability after applying netem's default.
    pub fn r_or_default(&self) -> f64 {
        self.r.unwrap_or(1.0 - self.p)
    }

    /// The long-run fraction of packets lost by this model (before outages,
    /// queue drops): Bernoulli `p`; Gilbert-Elliott
    /// `(r (1-k) + p (1-h)) / (p + r)` (the Good-state start if `p + r = 0`).
    pub fn stationary_loss_rate(&self) -> f64 {
        match self.model {
            LossModel::None => 0.0,
            LossModel::Bernoulli => self.p,
            LossModel::GilbertElliott => {
                let r = self.r_or_default();
                if self.p + r == 0.0 {
                    self.one_minus_k
                } else {
                    (r * self.one_minus_k + self.p * self.one_minus_h) / (self.p + r)
                }
            }
        }
    }

    fn validate(&self) -> Result<(), ConfigError> {
        check_probability("loss.p", self.p)?;
        if let Some(r) = self.r {
            check_probability("loss.r", r)?;
        }
        check_probability("loss.one_minus_h", self.one_minus_h)?;
        check_probability("loss.one_minus_k", self.one_minus_k)
    }
}

/// Whether packets may leave in a different order than they came.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Ordering {
    /// netem's behaviour: each packet leaves at its own push time + delay,
    /// so a packet overtakes earlier ones when the jitter exceeds their
    /// spacing.
    #[default]
    Overtake,
    /// A packet never leaves before one pushed earlier: its departure is
    /// `max(own time, previous departure)` (jitter then also delays the
    /// packets queued behind a slow one).
    Fifo,
}

impl FromStr for Ordering {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "overtake" => Ok(Ordering::Overtake),
            "fifo" => Ok(Ordering::Fifo),
            other => Err(format!("ordering must be \"overtake\" or \"fifo\", got \"{other}\"")),
        }
    }
}

impl TryFrom<String> for Ordering {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

impl From<Ordering> for String {
    fn from(o: Ordering) -> String {
        match o {
            Ordering::Overtake => "overtake".into(),
            Ordering::Fifo => "fifo".into(),
        }
    }
}

/// One direction of the link (netem options on one interface).
///
/// What happens to a packet pushed at `now`, in this order:
/// 1. inside an outage window: dropped (`outage_drops`);
/// 2. the loss model is stepped: lost (`lost`);
/// 3. with probability `duplicate` a second copy is made (`duplicated`);
///    each copy then goes on independently:
/// 4. rate limiter (if `rate_bytes_per_s > 0`): the copy waits for the
///    transmitter; if `queue_limit_packets` copies are already waiting or
///    being sent it is dropped (`queue_drops`), else it finishes
///    serialisation `(size + overhead_bytes) / rate` after the transmitter
///    frees up;
/// 5. reordering (netem `reorder P gap N`): once `reorder_gap - 1` copies
///    have gone through normally since the last reordered one, each copy is
///    sent immediately (no propagation delay) with probability `reorder`;
/// 6. otherwise it leaves `delay_s` + jitter after serialisation, subject to
///    `ordering`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkConfig {
    /// Base one-way delay (netem `delay TIME`), seconds, >= 0. Default 0.
    pub delay_s: f64,
    /// Jitter scale (netem `delay TIME JITTER`), seconds, >= 0: the
    /// half-width for `uniform`, the standard deviation for `normal`, the
    /// table scale for `pareto`/`pareto-normal`; must be 0 for `empirical`.
    /// Default 0.
    pub jitter_s: f64,
    /// Jitter shape: `"uniform"`, `"normal"`, `"pareto"`, `"pareto-normal"`,
    /// `"empirical"`. Default `"uniform"` (netem's).
    pub distribution: Distribution,
    /// File of measured delays for `distribution = "empirical"` (one delay in
    /// seconds per line, `#` comments); relative paths are taken from the
    /// working directory unless the caller used [`LinkConfig::resolve_paths`].
    /// Default: none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub table_path: Option<PathBuf>,
    /// Lag-1 correlation of the latent Gaussian that drives successive
    /// delays (see `distribution` module docs), in [0, 1). Default 0.
    pub correlation: f64,
    /// Loss process. Default: none.
    pub loss: LossConfig,
    /// Probability a surviving packet is delivered twice, in [0, 1].
    /// Default 0.
    pub duplicate: f64,
    /// Probability a packet is sent immediately, skipping the delay
    /// (netem `reorder`), in [0, 1]; needs `ordering = "overtake"`. Default 0.
    pub reorder: f64,
    /// netem's reorder `gap`: after a reordered packet, the next
    /// `reorder_gap - 1` packets are delayed normally, >= 1. Default 1.
    pub reorder_gap: u32,
    /// Bottleneck rate in bytes per second (netem `rate`); 0 = unlimited.
    /// Default 0.
    pub rate_bytes_per_s: f64,
    /// Bytes added to every packet's size by the rate limiter (netem `rate
    /// RATE PACKETOVERHEAD`, e.g. 28 for IPv4 + UDP headers), >= 0. Default 0.
    pub overhead_bytes: u32,
    /// Most packets waiting for (or in) the rate limiter's transmitter; a
    /// packet pushed when it is full is a queue drop; >= 1. Default 1000
    /// (netem's `limit`).
    pub queue_limit_packets: u32,
    /// Scheduled outages `[start_s, end_s]` on the clock driving the line:
    /// packets pushed at `start_s <= now < end_s` are dropped. Default none.
    pub outages: Vec<[f64; 2]>,
    /// `"overtake"` (netem) or `"fifo"`. Default `"overtake"`.
    pub ordering: Ordering,
}

impl Default for LinkConfig {
    fn default() -> Self {
        LinkConfig {
            delay_s: 0.0,
            jitter_s: 0.0,
            distribution: Distribution::Uniform,
            table_path: None,
            correlation: 0.0,
            loss: LossConfig::default(),
            duplicate: 0.0,
            reorder: 0.0,
            reorder_gap: 1,
            rate_bytes_per_s: 0.0,
            overhead_bytes: 0,
            queue_limit_packets: 1000,
            outages: Vec::new(),
            ordering: Ordering::Overtake,
        }
    }
}

fn check_probability(field: &str, value: f64) -> Result<(), ConfigError> {
    if (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(ConfigError::invalid(field, format!("must be within [0, 1], got {value}")))
    }
}

fn check_non_negative(field: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError::invalid(field, format!("must be finite and >= 0, got {value}")))
    }
}

impl LinkConfig {
    /// Checks every field; the error names the field path relative to this
    /// link (`loss.p`), see [`ConfigError::prefixed`]. Reads `table_path`
    /// when `distribution = "empirical"` to check it loads.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_fields()?;
        if self.distribution == Distribution::Empirical {
            self.load_table()?;
        }
        Ok(())
    }

    /// Everything [`validate`](Self::validate) checks except reading the table.
    pub(crate) fn validate_fields(&self) -> Result<(), ConfigError> {
        check_non_negative("delay_s", self.delay_s)?;
        check_non_negative("jitter_s", self.jitter_s)?;
        if !(self.correlation.is_finite() && (0.0..1.0).contains(&self.correlation)) {
            return Err(ConfigError::invalid(
                "correlation",
                format!("must be within [0, 1), got {}", self.correlation),
            ));
        }
        self.loss.validate()?;
        check_probability("duplicate", self.duplicate)?;
        check_probability("reorder", self.reorder)?;
        if self.reorder_gap == 0 {
            return Err(ConfigError::invalid("reorder_gap", "must be >= 1, got 0"));
        }
        if self.reorder > 0.0 && self.ordering == Ordering::Fifo {
            return Err(ConfigError::invalid(
                "reorder",
                format!("must be 0 with ordering = \"fifo\" (fifo never reorders), got {}", self.reorder),
            ));
        }
        check_non_negative("rate_bytes_per_s", self.rate_bytes_per_s)?;
        if self.queue_limit_packets == 0 {
            return Err(ConfigError::invalid("queue_limit_packets", "must be >= 1, got 0"));
        }
        for (i, window) in self.outages.iter().enumerate() {
            let [start, end] = *window;
            if !(start.is_finite() && end.is_finite() && start >= 0.0 && start < end) {
                return Err(ConfigError::invalid(
                    &format!("outages[{i}]"),
                    format!("must be [start_s, end_s] with 0 <= start_s < end_s, got [{start}, {end}]"),
                ));
            }
        }
        match (self.distribution, &self.table_path) {
            (Distribution::Empirical, None) => {
                return Err(ConfigError::invalid(
                    "table_path",
                    "is required with distribution = \"empirical\"",
                ))
            }
            (Distribution::Empirical, Some(_)) if self.jitter_s != 0.0 => {
                return Err(ConfigError::invalid(
                    "jitter_s",
                    format!(
                        "must be 0 with distribution = \"empirical\" (the table gives the spread), got {}",
                        self.jitter_s
                    ),
                ))
            }
            _ => {}
        }
        Ok(())
    }

    /// Loads the empirical table named by `table_path` (error on
    /// `table_path` naming the file and line).
    pub fn load_table(&self) -> Result<EmpiricalTable, ConfigError> {
        let path = self.table_path.as_ref().ok_or_else(|| {
            ConfigError::invalid("table_path", "is required with distribution = \"empirical\"")
        })?;
        EmpiricalTable::from_file(path)
            .map_err(|e| ConfigError::invalid("table_path", format!("could not be loaded: {e}")))
    }

    /// Makes a relative `table_path` relative to `base_dir` (the directory of
    /// the TOML file it came from).
    pub fn resolve_paths(&mut self, base_dir: &Path) {
        if let Some(path) = &self.table_path {
            if path.is_relative() {
                self.table_path = Some(base_dir.join(path));
            }
        }
    }
}

/// Both directions of the netsim relay.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetsimConfig {
    /// Ground to vehicle (commands, `tau_f`). Default: a perfect link.
    pub forward: LinkConfig,
    /// Vehicle to ground (state, `tau_b`). Default: a perfect link.
    pub backward: LinkConfig,
}

impl NetsimConfig {
    /// Checks both links; field paths start with `forward.` / `backward.`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.forward.validate().map_err(|e| e.prefixed("forward"))?;
        self.backward.validate().map_err(|e| e.prefixed("backward"))
    }

    /// Parses and validates a netsim TOML file's text (tables `[forward]`,
    /// `[backward]`). Relative table paths are left as written.
    pub fn from_toml_str(text: &str) -> Result<NetsimConfig, ConfigError> {
        let config: NetsimConfig = toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// Makes relative table paths of both links relative to `base_dir`.
    pub fn resolve_paths(&mut self, base_dir: &Path) {
        self.forward.resolve_paths(base_dir);
        self.backward.resolve_paths(base_dir);
    }
}
