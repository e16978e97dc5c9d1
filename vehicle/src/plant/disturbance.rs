//! Disturbance profiles `d_x(t)` (world force, N) and `d_Omega(t)` (body
//! torque, N m) of SPEC section 4. The same profile type serves both; its
//! values are in N for the force slot and N m for the torque slot.

use crate::error::{check, ConfigError};
use nalgebra::Vector3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// One disturbance profile, selected by `kind` in the scenario file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum DisturbanceProfile {
    /// No disturbance.
    #[default]
    None,
    /// `value` for all t (chapter 3 scenario II: [0.13, 0.2, 0.26]).
    Constant {
        /// Constant value (N or N m).
        value: [f64; 3],
    },
    /// `amplitude * atan(t / time_scale_s)`, the thesis's ramp
    /// `[0.13, 0.2, 0.26] atan(t/2)` (chapters 3 and 7) when left at defaults.
    AtanRamp {
        /// Per-axis amplitude (N or N m); default [0.13, 0.2, 0.26].
        #[serde(default = "thesis_amplitude")]
        amplitude: [f64; 3],
        /// Time scale, s; default 2.
        #[serde(default = "two")]
        time_scale_s: f64,
    },
    /// `offset + amplitude * sin(2 pi frequency_hz t + phase_rad)` per axis.
    Sinusoid {
        /// Per-axis amplitude (N or N m).
        amplitude: [f64; 3],
        /// Frequency, Hz.
        frequency_hz: f64,
        /// Per-axis phase, rad; default zero.
        #[serde(default)]
        phase_rad: [f64; 3],
        /// Per-axis offset (N or N m); default zero.
        #[serde(default)]
        offset: [f64; 3],
    },
    /// Seeded gusts: `mean + g(t)` with `g` a first-order Gauss-Markov
    /// process per axis (`g' = -g / time_constant_s + noise`), stationary
    /// standard deviation `sigma`, started from its stationary distribution
    /// and sampled exactly at every integrator step.
    GaussMarkov {
        /// Mean (N or N m); default zero.
        #[serde(default)]
        mean: [f64; 3],
        /// Stationary standard deviation per axis (N or N m).
        sigma: [f64; 3],
        /// Correlation time, s.
        time_constant_s: f64,
    },
}

fn thesis_amplitude() -> [f64; 3] {
    [0.13, 0.2, 0.26]
}
fn two() -> f64 {
    2.0
}

impl DisturbanceProfile {
    pub fn validate(&self, path: &str) -> Result<(), ConfigError> {
        match self {
            DisturbanceProfile::None => Ok(()),
            DisturbanceProfile::Constant { value } => check::finite3(&format!("{path}.value"), value),
            DisturbanceProfile::AtanRamp { amplitude, time_scale_s } => {
                check::finite3(&format!("{path}.amplitude"), amplitude)?;
                check::positive(&format!("{path}.time_scale_s"), *time_scale_s)
            }
            DisturbanceProfile::Sinusoid { amplitude, frequency_hz, phase_rad, offset } => {
                check::finite3(&format!("{path}.amplitude"), amplitude)?;
                check::non_negative(&format!("{path}.frequency_hz"), *frequency_hz)?;
                check::finite3(&format!("{path}.phase_rad"), phase_rad)?;
                check::finite3(&format!("{path}.offset"), offset)
            }
            DisturbanceProfile::GaussMarkov { mean, sigma, time_constant_s } => {
                check::finite3(&format!("{path}.mean"), mean)?;
                check::non_negative3(&format!("{path}.sigma"), sigma)?;
                check::positive(&format!("{path}.time_constant_s"), *time_constant_s)
            }
        }
    }
}

/// A profile being evaluated along one run (holds the gust state and RNG).
#[derive(Debug, Clone)]
pub struct Disturbance {
    profile: DisturbanceProfile,
    gust: Vector3<f64>,
    gust_started: bool,
    rng: ChaCha8Rng,
}

impl Disturbance {
    pub fn new(profile: DisturbanceProfile, rng: ChaCha8Rng) -> Disturbance {
        Disturbance { profile, gust: Vector3::zeros(), gust_started: false, rng }
    }

    /// The value over the step `[t_s, t_s + dt_s]`, called once per step in
    /// time order. Deterministic profiles are evaluated at the midpoint so a
    /// step-held value is second-order accurate; the gust advances by `dt_s`.
    pub fn next(&mut self, t_s: f64, dt_s: f64) -> Vector3<f64> {
        let tm = t_s + 0.5 * dt_s;
        match &self.profile {
            DisturbanceProfile::None => Vector3::zeros(),
            DisturbanceProfile::Constant { value } => Vector3::from(*value),
            DisturbanceProfile::AtanRamp { amplitude, time_scale_s } => {
                Vector3::from(*amplitude) * (tm / time_scale_s).atan()
            }
            DisturbanceProfile::Sinusoid { amplitude, frequency_hz, phase_rad, offset } => {
                let w = 2.0 * std::f64::consts::PI * frequency_hz;
                Vector3::from_fn(|i, _| offset[i] + amplitude[i] * (w * tm + phase_rad[i]).sin())
            }
            DisturbanceProfile::GaussMarkov { mean, sigma, time_constant_s } => {
                let (mean, sigma, tc) = (*mean, *sigma, *time_constant_s);
                // Exact discretisation: g_{k+1} = a g_k + sigma sqrt(1 - a^2) n,
                // started from the stationary distribution (a = 0).
                let a = if self.gust_started { (-dt_s / tc).exp() } else { 0.0 };
                self.gust_started = true;
                let b = (1.0 - a * a).max(0.0).sqrt();
                for (g, s) in self.gust.iter_mut().zip(sigma) {
                    let n: f64 = self.rng.sample(StandardNormal);
                    *g = a * *g + s * b * n;
                }
                Vector3::from(mean) + self.gust
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn deterministic_profiles_follow_their_formula() {
        let rng = ChaCha8Rng::seed_from_u64(1);
        let mut ramp = Disturbance::new(
            DisturbanceProfile::AtanRamp { amplitude: thesis_amplitude(), time_scale_s: 2.0 },
            rng.clone(),
        );
        // Midpoint evaluation: the step [3.999, 4.0] uses t = 3.9995.
        let d = ramp.next(3.999, 1e-3);
        let expected = Vector3::new(0.13, 0.2, 0.26) * (3.9995_f64 / 2.0).atan();
        assert!((d - expected).norm() < 1e-15);
        let mut sine = Disturbance::new(
            DisturbanceProfile::Sinusoid {
                amplitude: [1.0, 2.0, 0.0],
                frequency_hz: 0.5,
                phase_rad: [0.0, std::f64::consts::FRAC_PI_2, 0.0],
                offset: [0.0, 0.0, 3.0],
            },
            rng,
        );
        let d = sine.next(0.5, 0.0);
        // sin(pi/2) = 1, 2 sin(pi) = 0 (to rounding), offset 3.
        assert!((d - Vector3::new(1.0, 0.0, 3.0)).norm() < 1e-12);
    }

    #[test]
    fn gauss_markov_gusts_are_seeded_and_have_the_configured_statistics() {
        let profile = DisturbanceProfile::GaussMarkov {
            mean: [0.5, 0.0, 0.0],
            sigma: [0.2, 0.0, 1.0],
            time_constant_s: 0.05,
        };
        let run = |seed: u64| {
            let mut d = Disturbance::new(profile.clone(), ChaCha8Rng::seed_from_u64(seed));
            (0..200_000).map(|k| d.next(k as f64 * 1e-3, 1e-3)).collect::<Vec<_>>()
        };
        let a = run(7);
        assert_eq!(a, run(7));
        assert_ne!(a, run(8));
        let n = a.len() as f64;
        let mean_x = a.iter().map(|v| v.x).sum::<f64>() / n;
        let std_z = (a.iter().map(|v| v.z * v.z).sum::<f64>() / n).sqrt();
        // 200 s over a 0.05 s correlation time: ~2000 independent samples, so
        // the mean has a standard error ~0.2/sqrt(2000) = 0.0045 (0.02 is 4
        // sigma) and the standard deviation ~1/sqrt(4000) = 1.6 % (6 % bound).
        assert!((mean_x - 0.5).abs() < 0.02, "{mean_x}");
        assert!((std_z - 1.0).abs() < 0.06, "{std_z}");
        assert!(a.iter().all(|v| v.y == 0.0));
        // Lag-one correlation exp(-dt/tau) = 0.980.
        let c = a.windows(2).map(|w| w[0].z * w[1].z).sum::<f64>() / (n - 1.0) / (std_z * std_z);
        assert!((c - (-0.02_f64).exp()).abs() < 0.01, "{c}");
    }

    #[test]
    fn profiles_parse_from_toml_and_reject_unknown_fields() {
        let p: DisturbanceProfile = toml::from_str("kind = \"atan_ramp\"").unwrap();
        assert_eq!(p, DisturbanceProfile::AtanRamp { amplitude: thesis_amplitude(), time_scale_s: 2.0 });
        let p: DisturbanceProfile = toml::from_str("kind = \"constant\"\nvalue = [0.13, 0.2, 0.26]").unwrap();
        assert_eq!(p, DisturbanceProfile::Constant { value: [0.13, 0.2, 0.26] });
        assert!(toml::from_str::<DisturbanceProfile>("kind = \"constant\"\nvalue = [1, 2, 3]\nextra = 1")
            .is_err());
        let bad =
            DisturbanceProfile::GaussMarkov { mean: [0.0; 3], sigma: [-1.0, 0.0, 0.0], time_constant_s: 1.0 };
        let e = bad.validate("vehicle.disturbance.force").unwrap_err().to_string();
        assert!(e.starts_with("vehicle.disturbance.force.sigma must be non-negative"), "{e}");
    }
}
