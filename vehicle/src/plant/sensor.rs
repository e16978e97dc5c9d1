//! Seeded sensor model (SPEC section 4): the sampled state with optional
//! Gaussian noise and a constant bias per quantity (all zero by default).

use crate::error::{check, ConfigError};
use crate::frames::{hat, project_to_so3};
use crate::state::RigidBodyState;
use nalgebra::{Matrix3, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// Noise (standard deviation) and bias per quantity and axis.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorConfig {
    /// Position noise standard deviation, world frame, m; default 0.
    pub position_noise_m: [f64; 3],
    /// Position bias, world frame, m; default 0.
    pub position_bias_m: [f64; 3],
    /// Velocity noise standard deviation, world frame, m/s; default 0.
    pub velocity_noise_m_s: [f64; 3],
    /// Velocity bias, world frame, m/s; default 0.
    pub velocity_bias_m_s: [f64; 3],
    /// Attitude noise standard deviation, a body-frame rotation vector
    /// (`R_meas = R exp(hat(n))`), rad; default 0.
    pub attitude_noise_rad: [f64; 3],
    /// Attitude bias, body-frame rotation vector, rad; default 0.
    pub attitude_bias_rad: [f64; 3],
    /// Angular-velocity noise standard deviation, body frame, rad/s; default 0.
    pub omega_noise_rad_s: [f64; 3],
    /// Angular-velocity bias, body frame, rad/s; default 0.
    pub omega_bias_rad_s: [f64; 3],
}

impl SensorConfig {
    pub fn validate(&self, path: &str) -> Result<(), ConfigError> {
        check::non_negative3(&format!("{path}.position_noise_m"), &self.position_noise_m)?;
        check::finite3(&format!("{path}.position_bias_m"), &self.position_bias_m)?;
        check::non_negative3(&format!("{path}.velocity_noise_m_s"), &self.velocity_noise_m_s)?;
        check::finite3(&format!("{path}.velocity_bias_m_s"), &self.velocity_bias_m_s)?;
        check::non_negative3(&format!("{path}.attitude_noise_rad"), &self.attitude_noise_rad)?;
        check::finite3(&format!("{path}.attitude_bias_rad"), &self.attitude_bias_rad)?;
        check::non_negative3(&format!("{path}.omega_noise_rad_s"), &self.omega_noise_rad_s)?;
        check::finite3(&format!("{path}.omega_bias_rad_s"), &self.omega_bias_rad_s)
    }

    fn is_ideal(&self) -> bool {
        *self == SensorConfig::default()
    }
}

/// The sensor being sampled along one run.
#[derive(Debug, Clone)]
pub struct Sensor {
    config: SensorConfig,
    rng: ChaCha8Rng,
}

impl Sensor {
    pub fn new(config: SensorConfig, rng: ChaCha8Rng) -> Sensor {
        Sensor { config, rng }
    }

    fn noise(&mut self, std: &[f64; 3], bias: &[f64; 3]) -> Vector3<f64> {
        Vector3::from_fn(|i, _| {
            let n: f64 = if std[i] > 0.0 { self.rng.sample(StandardNormal) } else { 0.0 };
            bias[i] + std[i] * n
        })
    }

    /// One measurement of `truth`.
    pub fn measure(&mut self, truth: &RigidBodyState) -> RigidBodyState {
        if self.config.is_ideal() {
            return *truth;
        }
        let c = self.config.clone();
        let dp = self.noise(&c.position_noise_m, &c.position_bias_m);
        let dv = self.noise(&c.velocity_noise_m_s, &c.velocity_bias_m_s);
        let dr = self.noise(&c.attitude_noise_rad, &c.attitude_bias_rad);
        let dw = self.noise(&c.omega_noise_rad_s, &c.omega_bias_rad_s);
        RigidBodyState {
            position_m: truth.position_m + dp,
            velocity_m_s: truth.velocity_m_s + dv,
            world_from_body: project_to_so3(&(truth.world_from_body * exp_so3(&dr))),
            omega_body_rad_s: truth.omega_body_rad_s + dw,
        }
    }
}

/// `exp(hat(phi))` by Rodrigues' formula.
fn exp_so3(phi: &Vector3<f64>) -> Matrix3<f64> {
    let angle = phi.norm();
    if angle < 1e-12 {
        return Matrix3::identity() + hat(phi);
    }
    let k = hat(&(phi / angle));
    Matrix3::identity() + angle.sin() * k + (1.0 - angle.cos()) * k * k
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn ideal_sensor_is_exact_and_noisy_sensor_is_seeded_with_its_bias() {
        let truth = RigidBodyState { position_m: Vector3::new(1.0, 2.0, 3.0), ..Default::default() };
        let mut ideal = Sensor::new(SensorConfig::default(), ChaCha8Rng::seed_from_u64(1));
        assert_eq!(ideal.measure(&truth), truth);
        let config = SensorConfig {
            position_noise_m: [0.1, 0.0, 0.0],
            position_bias_m: [0.0, 0.5, 0.0],
            attitude_bias_rad: [0.0, 0.0, 0.1],
            ..Default::default()
        };
        let mut a = Sensor::new(config.clone(), ChaCha8Rng::seed_from_u64(3));
        let mut b = Sensor::new(config, ChaCha8Rng::seed_from_u64(3));
        let samples: Vec<_> = (0..20_000).map(|_| a.measure(&truth)).collect();
        let again: Vec<_> = (0..20_000).map(|_| b.measure(&truth)).collect();
        assert_eq!(samples, again);
        let n = samples.len() as f64;
        let mean_x = samples.iter().map(|s| s.position_m.x).sum::<f64>() / n;
        let std_x = (samples.iter().map(|s| (s.position_m.x - 1.0).powi(2)).sum::<f64>() / n).sqrt();
        // 20000 samples: standard error of the mean 0.1/141 = 7e-4 (bound
        // 3e-3), of the standard deviation 0.5 % (bound 3 %).
        assert!((mean_x - 1.0).abs() < 3e-3 && (std_x - 0.1).abs() < 3e-3, "{mean_x} {std_x}");
        assert!(samples.iter().all(|s| (s.position_m.y - 2.5).abs() < 1e-15 && s.position_m.z == 3.0));
        // Attitude bias: a 0.1 rad yaw rotation.
        let yaw = samples[0].world_from_body[(1, 0)].atan2(samples[0].world_from_body[(0, 0)]);
        assert!((yaw - 0.1).abs() < 1e-12);
    }
}
