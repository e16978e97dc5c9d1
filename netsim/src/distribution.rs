//! Delay distributions (netem's `delay TIME JITTER CORRELATION distribution
//! NAME`), the empirical table of measured delays, and the correlated latent
//! process that drives them.
//!
//! Every jitter sample is produced as `delay_s + jitter_s * shape(z)`, where
//! `z` is a standard normal *latent* value and `shape` maps it through the
//! distribution's quantile function (netem's definitions, see
//! [`Distribution`]). Successive latents follow a stationary Gaussian AR(1)
//! process (a Gaussian copula):
//!
//! `z_n = rho z_{n-1} + sqrt(1 - rho^2) e_n`, `e_n ~ N(0, 1)`, `z_0 ~ N(0, 1)`.
//!
//! Because `z_n ~ N(0, 1)` for every `n`, `u_n = Phi(z_n)` is exactly uniform
//! and the *marginal* delay distribution is the configured one whatever
//! `rho` is. (netem's own `correlation` mixes successive uniforms,
//! `u_n = (1 - rho) U + rho u_{n-1}`, which narrows the marginal; we do not
//! copy that.) The lag-1 correlation of the delays is then exactly `rho` for
//! `normal` jitter, and `(6 / pi) asin(rho / 2)` (the Spearman correlation of
//! the copula) for `uniform` jitter; for the other shapes it is a monotone
//! function of `rho` with the same rank correlation.

use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;
use std::str::FromStr;

/// netem's pareto table saturates at `32767 / NETEM_DIST_SCALE` (= 32767 /
/// 8192) jitter units: about 1.1 % of pareto samples sit on this cap.
pub const PARETO_CAP: f64 = 32767.0 / 8192.0;

/// Shape of the jitter around the base delay.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Distribution {
    /// netem's default: uniform on `[delay - jitter, delay + jitter]`.
    #[default]
    Uniform,
    /// Normal with mean `delay` and standard deviation `jitter`.
    Normal,
    /// netem's `pareto` table: `delay + jitter * (4/3) (U^(-1/3) - 1.5)`, a
    /// Pareto of shape 3 shifted to mean zero, capped at [`PARETO_CAP`]
    /// jitter units; its minimum is `delay - (2/3) jitter`.
    Pareto,
    /// netem's `paretonormal` table: `delay + jitter * (N(q) + 3 P(q)) / 4`
    /// where `N` and `P` are the normal and (capped) pareto jitter quantile
    /// functions taken at the *same* quantile `q` (that is how iproute2
    /// builds the table).
    ParetoNormal,
    /// Drawn from a table of measured delays ([`EmpiricalTable`]); the
    /// drawn value is added to `delay_s`, `jitter_s` is unused.
    Empirical,
}

impl Distribution {
    /// The names accepted in configuration files.
    pub const NAMES: [&'static str; 5] = ["uniform", "normal", "pareto", "pareto-normal", "empirical"];

    pub fn name(self) -> &'static str {
        match self {
            Distribution::Uniform => "uniform",
            Distribution::Normal => "normal",
            Distribution::Pareto => "pareto",
            Distribution::ParetoNormal => "pareto-normal",
            Distribution::Empirical => "empirical",
        }
    }
}

impl FromStr for Distribution {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "uniform" => Ok(Distribution::Uniform),
            "normal" => Ok(Distribution::Normal),
            "pareto" => Ok(Distribution::Pareto),
            "pareto-normal" | "paretonormal" => Ok(Distribution::ParetoNormal),
            "empirical" => Ok(Distribution::Empirical),
            other => Err(format!(
                "distribution must be one of \"uniform\", \"normal\", \"pareto\", \
                 \"pareto-normal\", \"empirical\", got \"{other}\""
            )),
        }
    }
}

impl TryFrom<String> for Distribution {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

impl From<Distribution> for String {
    fn from(d: Distribution) -> String {
        d.name().to_string()
    }
}

impl fmt::Display for Distribution {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Standard normal CDF `Phi(z)`.
///
/// Uses the Chebyshev-fitted `erfc` of Numerical Recipes (fractional error
/// below 1.2e-7 everywhere), far below the 1e-3 resolution of any test or
/// use here.
pub fn standard_normal_cdf(z: f64) -> f64 {
    0.5 * erfc(-z / std::f64::consts::SQRT_2)
}

/// Complementary error function (see [`standard_normal_cdf`]).
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let ans = t * poly.exp();
    if x >= 0.0 {
        ans
    } else {
        2.0 - ans
    }
}

/// netem's pareto jitter (in jitter units) at upper-tail probability
/// `tail = 1 - q`: `(4/3) (tail^(-1/3) - 1.5)`, capped at [`PARETO_CAP`].
pub fn pareto_units_from_tail(tail: f64) -> f64 {
    if tail <= 0.0 {
        return PARETO_CAP;
    }
    ((tail.powf(-1.0 / 3.0) - 1.5) * (4.0 / 3.0)).min(PARETO_CAP)
}

/// A table of measured one-way delays in seconds, sorted; sampling inverts
/// its step empirical CDF, so the delay line reproduces the table's own
/// distribution exactly.
#[derive(Debug, Clone, PartialEq)]
pub struct EmpiricalTable {
    sorted_delays_s: Vec<f64>,
}

/// Why a delay table could not be read; names the file (or `<string>`) and
/// the 1-based line.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TableError {
    #[error("{source_name}: cannot read: {message}")]
    Unreadable { source_name: String, message: String },
    #[error("{source_name}:{line}: {message}")]
    BadLine { source_name: String, line: usize, message: String },
    #[error("{source_name}: no delays in table")]
    Empty { source_name: String },
}

impl EmpiricalTable {
    /// Reads a file of measured delays: one delay in seconds per line, `#`
    /// starts a comment, blank lines are skipped.
    pub fn from_file(path: impl AsRef<Path>) -> Result<EmpiricalTable, TableError> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| TableError::Unreadable { source_name: name.clone(), message: e.to_string() })?;
        Self::parse(&text, &name)
    }

    /// Parses table text; `source_name` is what errors call it.
    pub fn parse(text: &str, source_name: &str) -> Result<EmpiricalTable, TableError> {
        let mut delays = Vec::new();
        for (index, raw) in text.lines().enumerate() {
            let content = raw.split('#').next().unwrap_or("").trim();
            if content.is_empty() {
                continue;
            }
            let bad = |message: String| TableError::BadLine {
                source_name: source_name.to_string(),
                line: index + 1,
                message,
            };
            let value: f64 = content
                .parse()
                .map_err(|_| bad(format!("expected a delay in seconds, got \"{content}\"")))?;
            if !value.is_finite() || value < 0.0 {
                return Err(bad(format!("delay must be finite and non-negative, got {value}")));
            }
            delays.push(value);
        }
        Self::from_samples(delays).map_err(|_| TableError::Empty { source_name: source_name.to_string() })
    }

    /// From delays in seconds (any order); refuses an empty list or
    /// non-finite/negative values.
    pub fn from_samples(mut delays_s: Vec<f64>) -> Result<EmpiricalTable, TableError> {
        if let Some(bad) = delays_s.iter().find(|d| !d.is_finite() || **d < 0.0) {
            return Err(TableError::BadLine {
                source_name: "<samples>".into(),
                line: 0,
                message: format!("delay must be finite and non-negative, got {bad}"),
            });
        }
        if delays_s.is_empty() {
            return Err(TableError::Empty { source_name: "<samples>".into() });
        }
        delays_s.sort_by(f64::total_cmp);
        Ok(EmpiricalTable { sorted_delays_s: delays_s })
    }

    /// The delays, ascending, in seconds.
    pub fn sorted_delays_s(&self) -> &[f64] {
        &self.sorted_delays_s
    }

    /// The table's empirical CDF at `delay_s` (fraction of entries <= it).
    pub fn cdf(&self, delay_s: f64) -> f64 {
        let below = self.sorted_delays_s.partition_point(|d| *d <= delay_s);
        below as f64 / self.sorted_delays_s.len() as f64
    }

    /// Inverse of the step CDF at `u` in `[0, 1)`.
    fn quantile(&self, u: f64) -> f64 {
        let n = self.sorted_delays_s.len();
        let index = ((u * n as f64) as usize).min(n - 1);
        self.sorted_delays_s[index]
    }
}

impl FromStr for EmpiricalTable {
    type Err = TableError;
    /// Parses table text; errors call the source `<string>`.
    fn from_str(text: &str) -> Result<Self, TableError> {
        Self::parse(text, "<string>")
    }
}

/// Draws one-way delays: the latent AR(1) process plus the shape mapping.
#[derive(Debug, Clone)]
pub(crate) struct DelaySampler {
    delay_s: f64,
    jitter_s: f64,
    distribution: Distribution,
    table: Option<EmpiricalTable>,
    rho: f64,
    innovation_scale: f64,
    latent: Option<f64>,
}

impl DelaySampler {
    pub(crate) fn new(
        delay_s: f64,
        jitter_s: f64,
        distribution: Distribution,
        table: Option<EmpiricalTable>,
        correlation: f64,
    ) -> DelaySampler {
        DelaySampler {
            delay_s,
            jitter_s,
            distribution,
            table,
            rho: correlation,
            innovation_scale: (1.0 - correlation * correlation).max(0.0).sqrt(),
            latent: None,
        }
    }

    /// Whether every sample is exactly `delay_s` (no randomness drawn).
    fn is_constant(&self) -> bool {
        self.distribution != Distribution::Empirical && self.jitter_s == 0.0
    }

    /// Next delay in seconds, never negative (netem sends a packet whose
    /// time is already past at once).
    pub(crate) fn sample_s<R: Rng>(&mut self, rng: &mut R) -> f64 {
        if self.is_constant() {
            return self.delay_s.max(0.0);
        }
        let e: f64 = rng.sample(StandardNormal);
        let z = match self.latent {
            Some(previous) => self.rho * previous + self.innovation_scale * e,
            None => e,
        };
        self.latent = Some(z);
        let delay = match self.distribution {
            Distribution::Normal => self.delay_s + self.jitter_s * z,
            Distribution::Uniform => {
                let u = standard_normal_cdf(z);
                self.delay_s + self.jitter_s * (2.0 * u - 1.0)
            }
            Distribution::Pareto => {
                let tail = standard_normal_cdf(-z);
                self.delay_s + self.jitter_s * pareto_units_from_tail(tail)
            }
            Distribution::ParetoNormal => {
                let tail = standard_normal_cdf(-z);
                self.delay_s + self.jitter_s * (z + 3.0 * pareto_units_from_tail(tail)) / 4.0
            }
            Distribution::Empirical => {
                let u = standard_normal_cdf(z);
                let drawn = self.table.as_ref().map_or(0.0, |t| t.quantile(u));
                self.delay_s + drawn
            }
        };
        delay.max(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_cdf_matches_tabulated_values() {
        // Reference values of Phi to 9 digits; the erfc fit is good to
        // ~1.2e-7 relative, so 2e-7 absolute is the honest bound.
        for (z, phi) in [
            (0.0, 0.5),
            (1.0, 0.841_344_746),
            (-1.0, 0.158_655_254),
            (2.0, 0.977_249_868),
            (-2.0, 0.022_750_132),
            (3.0, 0.998_650_102),
            (-3.5, 0.000_232_629),
        ] {
            assert!((standard_normal_cdf(z) - phi).abs() < 2e-7, "Phi({z})");
        }
    }

    #[test]
    fn pareto_units_follow_netem_table_formula() {
        // At tail 1 (q = 0) netem's table starts at (1 - 1.5) * 4/3 = -2/3.
        assert!((pareto_units_from_tail(1.0) + 2.0 / 3.0).abs() < 1e-12);
        // Median: tail 0.5 -> 0.5^(-1/3) = 1.259921.
        assert!((pareto_units_from_tail(0.5) - (1.259_921_05 - 1.5) * 4.0 / 3.0).abs() < 1e-8);
        assert_eq!(pareto_units_from_tail(1e-6), PARETO_CAP);
    }

    #[test]
    fn table_parsing_names_file_and_line() {
        let err = "0.1\n# comment\n\n0.2 # trailing\nabc\n".parse::<EmpiricalTable>().unwrap_err();
        assert_eq!(err.to_string(), "<string>:5: expected a delay in seconds, got \"abc\"");
        let err = EmpiricalTable::parse("0.1\n-0.5\n", "delays.txt").unwrap_err();
        assert!(err.to_string().starts_with("delays.txt:2: "), "{err}");
        let err = EmpiricalTable::parse("# nothing\n", "x.txt").unwrap_err();
        assert_eq!(err.to_string(), "x.txt: no delays in table");
        let table: EmpiricalTable = "0.3\n0.1 # a\n0.2".parse().unwrap();
        assert_eq!(table.sorted_delays_s(), &[0.1, 0.2, 0.3]);
        assert_eq!(table.cdf(0.2), 2.0 / 3.0);
    }

    #[test]
    fn distribution_names_round_trip() {
        for name in Distribution::NAMES {
            let d: Distribution = name.parse().unwrap();
            assert_eq!(d.name(), name);
        }
        let err = "laplace".parse::<Distribution>().unwrap_err();
        assert!(err.starts_with("distribution must be one of"), "{err}");
    }
}
