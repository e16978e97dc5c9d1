//! Actuation (SPEC sections 1 and 4): the "+" mixer, its inverse with
//! predictable desaturation, and first-order motors with an optional
//! rotor-inertia gyroscopic term.

use crate::params::VehicleParams;
use crate::state::Wrench;
use nalgebra::Vector3;

/// Spin direction of rotor i about body +z, from the yaw-torque formula of
/// SPEC section 1 (`k_d (w2^2 + w4^2 - w1^2 - w3^2)`: the drag reaction is
/// opposite to the spin, so rotors 2 and 4 spin about -z, 1 and 3 about +z).
pub const ROTOR_SPIN_SIGN: [f64; 4] = [1.0, -1.0, 1.0, -1.0];

/// The "+" layout mixer of SPEC section 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mixer {
    pub arm_m: f64,
    pub thrust_coeff_n_s2: f64,
    pub drag_coeff_nm_s2: f64,
    pub speed_min_rad_s: f64,
    pub speed_max_rad_s: f64,
}

/// Result of allocating one wrench request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Allocation {
    /// Commanded rotor speeds 1..4, within the limits.
    pub speeds_rad_s: [f64; 4],
    /// The wrench those speeds produce (equal to the request unless saturated).
    pub achieved: Wrench,
    /// True when the request could not be met within the speed limits.
    pub saturated: bool,
    /// Scale kept on the yaw torque (1: all of it).
    pub yaw_scale: f64,
    /// Scale kept on the roll/pitch torque (1: all of it).
    pub roll_pitch_scale: f64,
}

impl Mixer {
    pub fn from_params(p: &VehicleParams) -> Mixer {
        Mixer {
            arm_m: p.arm_m,
            thrust_coeff_n_s2: p.thrust_coeff_n_s2,
            drag_coeff_nm_s2: p.drag_coeff_nm_s2,
            speed_min_rad_s: p.motor_speed_min_rad_s,
            speed_max_rad_s: p.motor_speed_max_rad_s,
        }
    }

    /// Forward model of SPEC section 1: thrust `k_t sum w_i^2` and
    /// `tau = [l k_t (w2^2 - w4^2), l k_t (w3^2 - w1^2), k_d (w2^2 + w4^2 - w1^2 - w3^2)]`.
    pub fn wrench_from_speeds(&self, speeds_rad_s: &[f64; 4]) -> Wrench {
        let u = speeds_rad_s.map(|w| w * w);
        let (kt, kd, l) = (self.thrust_coeff_n_s2, self.drag_coeff_nm_s2, self.arm_m);
        Wrench {
            thrust_n: kt * (u[0] + u[1] + u[2] + u[3]),
            torque_body_nm: Vector3::new(
                l * kt * (u[1] - u[3]),
                l * kt * (u[2] - u[0]),
                kd * (u[1] + u[3] - u[0] - u[2]),
            ),
        }
    }

    /// Inverse allocation with desaturation in a fixed priority: the collective
    /// thrust is clamped to what four rotors can give, then the yaw torque is
    /// scaled down until the squared speeds fit, then (if yaw alone is not
    /// enough) the roll/pitch torque is scaled with yaw at zero. Thrust is
    /// therefore kept first, roll/pitch second, yaw last; the scaled request
    /// keeps its direction, so the response is predictable. Non-finite
    /// requests allocate as zero thrust and torque (and count as saturated).
    pub fn allocate(&self, request: &Wrench) -> Allocation {
        let (kt, kd, l) = (self.thrust_coeff_n_s2, self.drag_coeff_nm_s2, self.arm_m);
        let u_min = self.speed_min_rad_s * self.speed_min_rad_s;
        let u_max = self.speed_max_rad_s * self.speed_max_rad_s;
        let finite = request.is_finite();
        let req = if finite { *request } else { Wrench::default() };
        // Normalised request in squared-speed units.
        let f = (req.thrust_n / kt).clamp(4.0 * u_min, 4.0 * u_max);
        let x = req.torque_body_nm.x / (l * kt);
        let y = req.torque_body_nm.y / (l * kt);
        let z = if kd > 0.0 { req.torque_body_nm.z / kd } else { 0.0 };
        let base = [f / 4.0; 4];
        let rp = [-y / 2.0, x / 2.0, y / 2.0, -x / 2.0];
        let yaw = [-z / 4.0, z / 4.0, -z / 4.0, z / 4.0];
        // Largest s in [0, 1] with c + s d inside [u_min, u_max] for all rotors.
        let max_scale = |c: &[f64; 4], d: &[f64; 4]| {
            let mut s = 1.0_f64;
            for i in 0..4 {
                if d[i] > 0.0 {
                    s = s.min((u_max - c[i]) / d[i]);
                } else if d[i] < 0.0 {
                    s = s.min((u_min - c[i]) / d[i]);
                }
            }
            s.clamp(0.0, 1.0)
        };
        let with_rp: [f64; 4] = std::array::from_fn(|i| base[i] + rp[i]);
        let inside = with_rp.iter().all(|u| (u_min - 1e-9 * u_max..=u_max * (1.0 + 1e-12)).contains(u));
        let (rp_scale, yaw_scale) =
            if inside { (1.0, max_scale(&with_rp, &yaw)) } else { (max_scale(&base, &rp), 0.0) };
        let u: [f64; 4] =
            std::array::from_fn(|i| (base[i] + rp_scale * rp[i] + yaw_scale * yaw[i]).clamp(u_min, u_max));
        let speeds = u.map(f64::sqrt);
        let achieved = self.wrench_from_speeds(&speeds);
        // Saturated when what is achieved differs from the request by more
        // than rounding (relative 1e-9 of the largest achievable thrust).
        let tol = 1e-9 * kt * u_max;
        let saturated = !finite
            || (achieved.thrust_n - req.thrust_n).abs() > tol
            || (achieved.torque_body_nm - req.torque_body_nm).amax() > tol * l.max(kd / kt);
        Allocation { speeds_rad_s: speeds, achieved, saturated, yaw_scale, roll_pitch_scale: rp_scale }
    }
}

/// First-order motors `w' = (w_cmd - w) / tau_m`, integrated exactly over a
/// step, and the gyroscopic torque of the spinning rotors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motors {
    pub time_constant_s: f64,
    /// Rotor (plus propeller) inertia about its axis; 0 disables the gyroscopic term.
    pub rotor_inertia_kg_m2: f64,
    pub speeds_rad_s: [f64; 4],
}

impl Motors {
    /// Moves the speeds toward `command` over `dt_s` (exact for a held
    /// command; `time_constant_s = 0` means no lag).
    pub fn advance(&mut self, command: &[f64; 4], dt_s: f64) {
        let alpha = if self.time_constant_s > 0.0 { 1.0 - (-dt_s / self.time_constant_s).exp() } else { 1.0 };
        for (w, c) in self.speeds_rad_s.iter_mut().zip(command) {
            *w += alpha * (c - *w);
        }
    }

    /// `-Omega x h_r`, `h_r = I_r sum_i s_i w_i e3` the rotors' angular momentum
    /// in the body frame (s_i = [`ROTOR_SPIN_SIGN`]).
    pub fn gyroscopic_torque_nm(&self, omega_body_rad_s: &Vector3<f64>) -> Vector3<f64> {
        if self.rotor_inertia_kg_m2 == 0.0 {
            return Vector3::zeros();
        }
        let spin: f64 = (0..4).map(|i| ROTOR_SPIN_SIGN[i] * self.speeds_rad_s[i]).sum();
        -omega_body_rad_s.cross(&Vector3::new(0.0, 0.0, self.rotor_inertia_kg_m2 * spin))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Preset;

    fn mixer() -> Mixer {
        Mixer::from_params(&Preset::ThesisCh5.params())
    }

    #[test]
    fn mixer_round_trips_a_feasible_wrench() {
        let m = mixer();
        let req = Wrench { thrust_n: 5.0, torque_body_nm: Vector3::new(0.05, -0.08, 0.01) };
        let a = m.allocate(&req);
        assert!(!a.saturated);
        // Inverse then forward: rounding only (1e-12 N, 1e-12 N m).
        assert!((a.achieved.thrust_n - 5.0).abs() < 1e-12);
        assert!((a.achieved.torque_body_nm - req.torque_body_nm).norm() < 1e-12);
        assert!((m.wrench_from_speeds(&a.speeds_rad_s).thrust_n - 5.0).abs() < 1e-12);
        // The "+" geometry: roll torque speeds up rotor 2 (+y) over rotor 4.
        assert!(a.speeds_rad_s[1] > a.speeds_rad_s[3]);
        // Pitch about +y is produced by rotor 3 (-x) over rotor 1 (+x): tau_y < 0 here.
        assert!(a.speeds_rad_s[0] > a.speeds_rad_s[2]);
    }

    #[test]
    fn desaturation_drops_yaw_first_then_roll_pitch_and_keeps_thrust() {
        let m = mixer();
        let hover = 0.468 * 9.81;
        // Big yaw only: thrust and roll/pitch kept exactly, yaw cut.
        let req = Wrench { thrust_n: hover, torque_body_nm: Vector3::new(0.1, 0.0, 0.5) };
        let a = m.allocate(&req);
        assert!(a.saturated && a.yaw_scale < 1.0 && a.roll_pitch_scale == 1.0);
        assert!((a.achieved.thrust_n - hover).abs() < 1e-9);
        assert!((a.achieved.torque_body_nm.x - 0.1).abs() < 1e-9);
        assert!(a.achieved.torque_body_nm.z > 0.0 && a.achieved.torque_body_nm.z < 0.5);
        // Roll/pitch beyond authority: yaw zero, roll/pitch scaled along its direction, thrust kept.
        let req = Wrench { thrust_n: hover, torque_body_nm: Vector3::new(3.0, 4.0, 0.01) };
        let a = m.allocate(&req);
        assert!(a.saturated && a.yaw_scale == 0.0 && a.roll_pitch_scale < 1.0);
        assert!((a.achieved.thrust_n - hover).abs() < 1e-9);
        let t = a.achieved.torque_body_nm;
        assert!((t.x / t.y - 0.75).abs() < 1e-9 && t.z.abs() < 1e-12);
        // Thrust beyond four rotors at full speed: clamped to the maximum.
        let a = m.allocate(&Wrench { thrust_n: 100.0, torque_body_nm: Vector3::zeros() });
        assert!(a.saturated);
        assert!((a.achieved.thrust_n - 4.0 * 2.98e-6 * 880.0 * 880.0).abs() < 1e-9);
        // Negative thrust cannot be produced: zero speeds (w_min = 0).
        let a = m.allocate(&Wrench { thrust_n: -1.0, torque_body_nm: Vector3::zeros() });
        assert!(a.saturated && a.speeds_rad_s == [0.0; 4]);
        let a = m.allocate(&Wrench { thrust_n: f64::NAN, torque_body_nm: Vector3::zeros() });
        assert!(a.saturated && a.achieved.is_finite());
    }

    #[test]
    fn motor_lag_is_first_order_and_gyro_torque_follows_spin_imbalance() {
        let mut motors = Motors { time_constant_s: 0.02, rotor_inertia_kg_m2: 1e-5, speeds_rad_s: [0.0; 4] };
        for _ in 0..20 {
            motors.advance(&[600.0; 4], 1e-3);
        }
        // After one time constant: 1 - e^-1 of the step (exact discretisation).
        assert!((motors.speeds_rad_s[0] - 600.0 * (1.0 - (-1.0_f64).exp())).abs() < 1e-9);
        // Balanced spins: no gyroscopic torque; imbalanced: -Omega x h.
        assert!(motors.gyroscopic_torque_nm(&Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-12);
        motors.speeds_rad_s = [500.0, 400.0, 500.0, 400.0];
        let tau = motors.gyroscopic_torque_nm(&Vector3::new(1.0, 0.0, 0.0));
        // h = 1e-5 * 200 e3 = 2e-3 e3; -x cross (2e-3 z) = +2e-3 y.
        assert!((tau - Vector3::new(0.0, 2e-3, 0.0)).norm() < 1e-12);
    }
}
