//! The simulated plant: rigid body + actuation + disturbances + sensor +
//! ground plane, the first [`PlantBackend`].

use crate::backend::{ActuationReport, BackendInfo, PlantBackend, PlantInput};
use crate::config::{ActuationKind, VehicleConfig};
use crate::error::ConfigError;
use crate::frames::{e3, world_from_body_from_euler_zyx, GRAVITY_M_S2};
use crate::plant::actuation::{Mixer, Motors};
use crate::plant::disturbance::Disturbance;
use crate::plant::dynamics::{step_rigid_body, ExternalWrench, RigidBodyModel};
use crate::plant::sensor::Sensor;
use crate::state::{RigidBodyState, Wrench};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use teleop_protocol::Capabilities;

/// RNG streams derived from the one vehicle seed, so adding noise to one
/// quantity does not change another's sequence.
const STREAM_FORCE: u64 = 1;
const STREAM_TORQUE: u64 = 2;
const STREAM_SENSOR: u64 = 3;

fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream);
    r
}

/// The SPEC section 4 truth plant.
#[derive(Debug, Clone)]
pub struct SimulatedPlant {
    model: RigidBodyModel,
    mixer: Mixer,
    /// `Some` for `motors` actuation.
    motors: Option<Motors>,
    state: RigidBodyState,
    /// Plant time since the start of the run, s (for the disturbance profiles).
    time_s: f64,
    force: Disturbance,
    torque: Disturbance,
    sensor: Sensor,
    ground_plane: bool,
    applied: Wrench,
    info: BackendInfo,
    /// True seconds per vehicle-clock second, `1 / (1 + drift_ppm 1e-6)`: the
    /// motor loop steps on the vehicle clock, physics runs in true time.
    true_per_vehicle: f64,
}

impl SimulatedPlant {
    pub fn new(config: &VehicleConfig, seed: u64) -> Result<SimulatedPlant, ConfigError> {
        config.validate()?;
        let p = config.params();
        let model = RigidBodyModel {
            mass_kg: p.mass_kg,
            inertia_kg_m2: p.inertia_matrix_kg_m2(),
            r_g_body_m: p.r_g(),
            translation: config.translation,
            rotation: config.rotation,
        };
        let motors = match config.actuation.kind {
            ActuationKind::Ideal => None,
            ActuationKind::Motors => Some(Motors {
                time_constant_s: config.actuation.motor_time_constant_s,
                rotor_inertia_kg_m2: config.actuation.rotor_inertia_kg_m2,
                // Armed at start (in the air): spinning at hover for the
                // true mass, so the run does not first drop while the motors
                // spin up. Disarmed: still.
                speeds_rad_s: if config.armed_at_start {
                    [(p.mass_kg * GRAVITY_M_S2 / (4.0 * p.thrust_coeff_n_s2))
                        .sqrt()
                        .clamp(p.motor_speed_min_rad_s, p.motor_speed_max_rad_s); 4]
                } else {
                    [0.0; 4]
                },
            }),
        };
        let i = &config.initial;
        let state = RigidBodyState {
            position_m: Vector3::from(i.position_m),
            velocity_m_s: Vector3::from(i.velocity_m_s),
            world_from_body: world_from_body_from_euler_zyx(&Vector3::from(i.euler_zyx_rad)),
            omega_body_rad_s: Vector3::from(i.omega_body_rad_s),
        };
        let mut caps = Capabilities::SIMULATED;
        if motors.is_some() {
            caps |= Capabilities::MOTORS;
        }
        Ok(SimulatedPlant {
            model,
            mixer: Mixer::from_params(&p),
            motors,
            state,
            time_s: 0.0,
            force: Disturbance::new(config.disturbance.force.clone(), rng(seed, STREAM_FORCE)),
            torque: Disturbance::new(config.disturbance.torque.clone(), rng(seed, STREAM_TORQUE)),
            sensor: Sensor::new(config.sensor.clone(), rng(seed, STREAM_SENSOR)),
            ground_plane: config.ground_plane,
            applied: motors
                .map(|m| Mixer::from_params(&p).wrench_from_speeds(&m.speeds_rad_s))
                .unwrap_or_default(),
            info: BackendInfo { nominal: config.nominal(), capabilities: Capabilities(caps) },
            true_per_vehicle: 1.0 / config.clock.rate(),
        })
    }

    pub fn model(&self) -> &RigidBodyModel {
        &self.model
    }

    /// Plant (true) time since the start, s.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Simple contact with the plane z = 0: the body cannot go below it,
    /// velocity into it is removed, and while the net upward force does not
    /// lift it the body rests (static friction: no sliding, no rotation).
    fn apply_ground_plane(&mut self, external: &ExternalWrench) {
        if !self.ground_plane || self.state.position_m.z > 0.0 {
            return;
        }
        self.state.position_m.z = 0.0;
        self.state.velocity_m_s.z = self.state.velocity_m_s.z.max(0.0);
        let lift = (self.state.world_from_body * (self.applied.thrust_n * e3())).z + external.force_world_n.z;
        if lift <= self.model.mass_kg * GRAVITY_M_S2 {
            self.state.velocity_m_s = Vector3::zeros();
            self.state.omega_body_rad_s = Vector3::zeros();
        }
    }
}

impl PlantBackend for SimulatedPlant {
    /// `dt_s` is on the vehicle clock (the motor loop's step); the physics
    /// advances by the corresponding true time.
    fn step(&mut self, dt_vehicle_s: f64, input: &PlantInput) -> ActuationReport {
        let dt_s = dt_vehicle_s * self.true_per_vehicle;
        let mut report = ActuationReport::default();
        let mut gyro = Vector3::zeros();
        match (&mut self.motors, input) {
            // The onboard failsafe's wrench is applied like any other.
            (None, PlantInput::Wrench(w) | PlantInput::Failsafe(w)) => {
                self.applied = if w.is_finite() { *w } else { Wrench::default() };
                report.saturated = !w.is_finite();
            }
            (None, PlantInput::MotorsOff) => self.applied = Wrench::default(),
            (Some(motors), PlantInput::Wrench(w) | PlantInput::Failsafe(w)) => {
                let alloc = self.mixer.allocate(w);
                motors.advance(&alloc.speeds_rad_s, dt_s);
                self.applied = self.mixer.wrench_from_speeds(&motors.speeds_rad_s);
                gyro = motors.gyroscopic_torque_nm(&self.state.omega_body_rad_s);
                if alloc.saturated {
                    report.saturated = true;
                    if w.is_finite() {
                        report.thrust_shortfall_n = (w.thrust_n - alloc.achieved.thrust_n).abs();
                        report.torque_shortfall_nm =
                            (w.torque_body_nm - alloc.achieved.torque_body_nm).norm();
                    }
                }
            }
            (Some(motors), PlantInput::MotorsOff) => {
                motors.advance(&[0.0; 4], dt_s);
                self.applied = self.mixer.wrench_from_speeds(&motors.speeds_rad_s);
                gyro = motors.gyroscopic_torque_nm(&self.state.omega_body_rad_s);
            }
        }
        let external = ExternalWrench {
            force_world_n: self.force.next(self.time_s, dt_s),
            torque_body_nm: self.torque.next(self.time_s, dt_s) + gyro,
        };
        self.state = step_rigid_body(&self.model, &self.state, &self.applied, &external, dt_s);
        self.apply_ground_plane(&external);
        self.time_s += dt_s;
        report
    }

    fn sample(&mut self) -> RigidBodyState {
        self.sensor.measure(&self.state)
    }

    fn truth(&self) -> Option<RigidBodyState> {
        Some(self.state)
    }

    fn info(&self) -> BackendInfo {
        self.info
    }

    fn motor_speeds_rad_s(&self) -> [f64; 4] {
        self.motors.map(|m| m.speeds_rad_s).unwrap_or([0.0; 4])
    }

    fn applied_wrench(&self) -> Wrench {
        self.applied
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::disturbance::DisturbanceProfile;

    #[test]
    fn ground_plane_stops_a_fall_and_holds_the_body_at_rest() {
        let config = VehicleConfig {
            ground_plane: true,
            initial: crate::config::InitialStateConfig { position_m: [0.0, 0.0, 1.0], ..Default::default() },
            ..Default::default()
        };
        let mut plant = SimulatedPlant::new(&config, 1).unwrap();
        for _ in 0..2000 {
            plant.step(1e-3, &PlantInput::MotorsOff);
        }
        let s = plant.truth().unwrap();
        assert_eq!(s.position_m.z, 0.0);
        assert_eq!(s.velocity_m_s, Vector3::zeros());
        // Thrust above weight lifts it off again.
        for _ in 0..500 {
            plant.step(1e-3, &PlantInput::Wrench(Wrench { thrust_n: 6.0, torque_body_nm: Vector3::zeros() }));
        }
        assert!(plant.truth().unwrap().position_m.z > 0.1);
    }

    #[test]
    fn constant_force_disturbance_accelerates_the_body() {
        let mut config = VehicleConfig::default();
        config.disturbance.force = DisturbanceProfile::Constant { value: [0.468, 0.0, 0.0] };
        let mut plant = SimulatedPlant::new(&config, 1).unwrap();
        let hover = Wrench { thrust_n: 0.468 * GRAVITY_M_S2, torque_body_nm: Vector3::zeros() };
        for _ in 0..1000 {
            plant.step(1e-3, &PlantInput::Wrench(hover));
        }
        // 1 m/s^2 for 1 s: x = 0.5 m exactly for RK4 (rounding margin 1e-9).
        let s = plant.truth().unwrap();
        assert!((s.position_m - Vector3::new(0.5, 0.0, 0.0)).norm() < 1e-9, "{}", s.position_m);
    }

    #[test]
    fn motors_report_saturation_and_spin_down_when_off() {
        let config = VehicleConfig {
            actuation: crate::config::ActuationConfig { kind: ActuationKind::Motors, ..Default::default() },
            ..Default::default()
        };
        let mut plant = SimulatedPlant::new(&config, 1).unwrap();
        assert!(plant.info().capabilities.has(Capabilities::MOTORS));
        let r = plant
            .step(1e-3, &PlantInput::Wrench(Wrench { thrust_n: 50.0, torque_body_nm: Vector3::zeros() }));
        assert!(r.saturated);
        let max_thrust = 4.0 * 2.98e-6 * 880.0_f64.powi(2);
        assert!((r.thrust_shortfall_n - (50.0 - max_thrust)).abs() < 1e-9);
        for _ in 0..200 {
            plant.step(1e-3, &PlantInput::MotorsOff);
        }
        // Ten time constants of decay: below 1e-4 of the start.
        assert!(plant.motor_speeds_rad_s().iter().all(|w| *w < 880.0 * 1e-4));
    }

    #[test]
    fn config_options_reach_the_plant() {
        let mut config = VehicleConfig {
            preset: crate::params::Preset::F4501kg,
            translation: crate::plant::dynamics::TranslationModel::SimplifiedCh4,
            ..Default::default()
        };
        config.params.r_g_body_m = Some([0.02, 0.02, 0.01]);
        let plant = SimulatedPlant::new(&config, 1).unwrap();
        assert_eq!(plant.model().translation, crate::plant::dynamics::TranslationModel::SimplifiedCh4);
        assert_eq!(plant.model().r_g_body_m, Vector3::new(0.02, 0.02, 0.01));
        assert_eq!(plant.model().mass_kg, 1.0);
        // Ideal actuation starts with nothing applied; motors start still
        // when disarmed, at hover when armed at start (in the air).
        assert_eq!(plant.applied_wrench(), Wrench::default());
        config.actuation.kind = ActuationKind::Motors;
        let plant = SimulatedPlant::new(&config, 1).unwrap();
        assert_eq!(plant.applied_wrench().thrust_n, 0.0);
        config.armed_at_start = true;
        let plant = SimulatedPlant::new(&config, 1).unwrap();
        assert!((plant.applied_wrench().thrust_n - GRAVITY_M_S2).abs() < 1e-9);
    }

    #[test]
    fn rotor_gyroscopic_torque_precesses_a_rolling_body() {
        let mut config = VehicleConfig {
            actuation: crate::config::ActuationConfig {
                kind: ActuationKind::Motors,
                rotor_inertia_kg_m2: 1e-4,
                motor_time_constant_s: 0.0,
            },
            ..Default::default()
        };
        config.initial.omega_body_rad_s = [1.0, 0.0, 0.0];
        // A yaw request makes rotors 1, 3 (spinning about +z) faster than 2, 4.
        let request =
            Wrench { thrust_n: 0.468 * GRAVITY_M_S2, torque_body_nm: Vector3::new(0.0, 0.0, -0.01) };
        let run = |config: &VehicleConfig| {
            let mut plant = SimulatedPlant::new(config, 1).unwrap();
            for _ in 0..10 {
                plant.step(1e-3, &PlantInput::Wrench(request));
            }
            plant.truth().unwrap().omega_body_rad_s
        };
        let with = run(&config);
        config.actuation.rotor_inertia_kg_m2 = 0.0;
        let without = run(&config);
        let w = Mixer::from_params(&config.params()).allocate(&request).speeds_rad_s;
        let spin = w[0] - w[1] + w[2] - w[3];
        // -Omega x h with Omega = x, h = I_r spin z: pitch acceleration
        // I_r spin / I_y for 10 ms. Omega changes by under 1 % over the run,
        // so the first-order estimate holds to a few percent (bound 5 %).
        let expected = 1e-4 * spin / 4.1e-3 * 0.01;
        assert!(spin > 0.0);
        assert!(((with.y - without.y) / expected - 1.0).abs() < 0.05, "{with} {without} {expected}");
    }

    #[test]
    fn a_drifting_vehicle_clock_does_not_change_the_physics_rate() {
        let mut config = VehicleConfig::default();
        config.clock.drift_ppm = 1000.0;
        let mut plant = SimulatedPlant::new(&config, 1).unwrap();
        // 1001 ms of a clock running 1000 ppm fast is 1 s of true time.
        for _ in 0..1001 {
            plant.step(1e-3, &PlantInput::MotorsOff);
        }
        assert!((plant.time_s() - 1.0).abs() < 1e-12);
        // Free fall over exactly one true second (RK4 exact; rounding margin).
        assert!((plant.truth().unwrap().position_m.z + 0.5 * GRAVITY_M_S2).abs() < 1e-9);
    }
}
