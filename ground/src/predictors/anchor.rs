//! One replay reused across ticks (issue 15, item 2): the replay
//! predictor's cost per tick no longer grows with the horizon.
//!
//! **The anchor.** With the CG at O and the rigid-body rotation law, SPEC
//! section 4's equations under a given command list are a cascade:
//! `Omega' = I^-1 (tau + d_Omega - Omega x I Omega)` involves `Omega`
//! alone, `R' = R hat(Omega)` is linear in `R`, and `v' = -g e3 + (R e3 f +
//! d_x) / m` is affine in `R`. The anchor is one replay of the nominal
//! trajectory in its own frame (from `R = I`, `x = v = 0`), with a node at
//! every command apply time holding its state and the moments `Y_n(t) =
//! int y(s) (s - t_a)^n ds` of its thrust acceleration `y = M e3 f / m`
//! (`n = 0..3`) and `W_n(t) = int Omega_a(s) (s - t_a)^n ds` of its body
//! rate (`n = 0..2`). It is integrated once, and extended by the new
//! commands on each tick.
//!
//! **Carrying a measurement over it.** A vehicle at `(x, v, R, Omega)` at a
//! node `g` flies `R(t) = W F(t) M(t)` with `W = R M_g^T`, `Omega(t) =
//! Omega_a(t) + delta(t)`, where the anchor's own `M`, `Omega_a` carry all
//! of the commands' discontinuities and the deviation solves
//!
//! `delta' = I^-1 (dtau - (Omega_a + delta) x I (Omega_a + delta) + Omega_a x I Omega_a)`,
//! `F' = F hat(M delta)`, `delta(g) = Omega - Omega_a(g)`, `F(g) = I`,
//!
//! with `dtau` the torque estimate's change since the anchor. The command
//! torques cancel and `M` is an integral of them, so the deviation is
//! smooth, and RK4 takes it in steps of up to `step` (100 ms, or a turn
//! of the anchor by `MAX_TURN_PER_STEP_RAD`), not one per command;
//! `Omega_a` enters linearly, as its mean-square quadratic over each step
//! (from `W_n`). With `dt = k - g` and `c = -g e3 + d_x / m`,
//! the state at a later node `k` is exactly
//!
//! `R_k = W F_k M_k`, `Omega_k = Omega_a(k) + delta(k)`,
//! `v_k = v + c dt + W (V_k - V_g + g e3 dt) + W int_g^k (F - I) y ds`,
//! `x_k = x + v dt + c dt^2 / 2 + W (P_k - P_g - V_g dt + g e3 dt^2 / 2) + W int_g^k (k - s) (F - I) y ds`,
//!
//! the integrals taken from `Y_n` with `F - I` quadratic over each step
//! (at its ends and its Hermite midpoint). Nothing is linearised: the
//! deviation is carried to the accuracy of its integration, which the
//! tests check against a fresh 1 ms replay; one larger than
//! `MAX_DEVIATION_RAD_S` starts a new anchor through the measurement.

use nalgebra::{Matrix3, Vector3};
use std::collections::VecDeque;
use teleop_model::dynamics::{step_rigid_body, ExternalWrench, RigidBodyModel, RotationModel};
use teleop_model::frames::{hat, reorthonormalize, GRAVITY_M_S2};
use teleop_model::{RigidBodyState, Wrench};
use teleop_protocol::Time;

/// An anchor older than this is replaced: it bounds the moments' powers
/// of `s - t_a` (rounding) and the anchor frame's free fall.
const MAX_AGE: Time = Time::from_millis(5_000);

/// Largest body-rate deviation carried [rad/s]: the measured rate's at the
/// join plus what the torque estimate's change adds over the horizon. A
/// deviation is carried exactly to the deviation's integration accuracy,
/// which falls with its size where the anchor turns fast (a controller
/// chattering on noisy measurements: 0.2 mm at 2 s horizons with 0.2 rad/s
/// deviations); past this, a new anchor through the measurement is cheaper
/// than small steps.
const MAX_DEVIATION_RAD_S: f64 = 0.05;

/// Most the anchor may turn within one step of the deviation [rad].
const MAX_TURN_PER_STEP_RAD: f64 = 0.02;

/// Whether a replay with `model` can reuse an anchor: CG at O and the rigid
/// body's own rotation law (with `r_G != 0` gravity torques the body, and
/// the Euler-angle model of chapter 5 depends on the attitude itself).
pub fn reusable(model: &RigidBodyModel) -> bool {
    model.r_g_body_m == Vector3::zeros() && model.rotation == RotationModel::RigidBody
}

/// Why [`Anchor::carry`] refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Miss {
    /// The join or the end is not a node (a command replaced, or the
    /// anchor no longer reaches back to the join).
    NoNode,
    /// The deviation is larger than `MAX_DEVIATION_RAD_S`.
    TooFar,
}

#[derive(Debug, Clone, Copy)]
struct Node {
    time: Time,
    /// The anchor's state, in its own frame (`world_from_body` is `M`).
    state: RigidBodyState,
    /// `Y_n` at `time`, `n = 0..3` [m/s s^n].
    thrust_moments: [Vector3<f64>; 4],
    /// `int Omega_a(s) (s - t_a)^n ds` at `time`, `n = 0..2` [rad s^n].
    omega_moments: [Vector3<f64>; 3],
    /// `int |Omega_a| ds` at `time`: how far the anchor has turned [rad].
    turned_rad: f64,
}

/// The anchored replay: nodes at command apply times from the latest
/// join up to the last command integrated.
#[derive(Debug, Clone)]
pub struct Anchor {
    model: RigidBodyModel,
    inertia_inverse: Matrix3<f64>,
    /// The torque disturbance it was integrated with (body frame, N m).
    torque_body_nm: Vector3<f64>,
    start: Time,
    nodes: VecDeque<Node>,
}

impl Anchor {
    /// A new anchor at `time` with body rate `omega_body_rad_s`, for `model`
    /// and the torque disturbance `torque_body_nm`.
    pub fn new(
        model: &RigidBodyModel,
        torque_body_nm: &Vector3<f64>,
        time: Time,
        omega_body_rad_s: &Vector3<f64>,
    ) -> Anchor {
        let state = RigidBodyState {
            position_m: Vector3::zeros(),
            velocity_m_s: Vector3::zeros(),
            world_from_body: Matrix3::identity(),
            omega_body_rad_s: *omega_body_rad_s,
        };
        let mut nodes = VecDeque::new();
        nodes.push_back(Node {
            time,
            state,
            thrust_moments: [Vector3::zeros(); 4],
            omega_moments: [Vector3::zeros(); 3],
            turned_rad: 0.0,
        });
        Anchor {
            model: *model,
            inertia_inverse: model.inertia_kg_m2.try_inverse().unwrap_or_else(Matrix3::zeros),
            torque_body_nm: *torque_body_nm,
            start: time,
            nodes,
        }
    }

    /// Whether it was integrated with `model` and is young enough at `join`.
    pub fn serves(&self, model: &RigidBodyModel, join: Time) -> bool {
        self.model == *model && join >= self.start && join - self.start <= MAX_AGE
    }

    /// How old it is at `t`.
    pub fn age_at(&self, t: Time) -> Time {
        (t - self.start).max(Time::ZERO)
    }

    /// Time of its last node.
    pub fn end(&self) -> Time {
        self.nodes.back().map_or(self.start, |n| n.time)
    }

    /// A command now acts from `apply_at`: nodes after it were integrated
    /// over what it replaced. Returns false when no node is left.
    pub fn truncate_after(&mut self, apply_at: Time) -> bool {
        while self.nodes.back().is_some_and(|n| n.time > apply_at) {
            self.nodes.pop_back();
        }
        !self.nodes.is_empty()
    }

    /// Drops the nodes before `time` (no later measurement joins there).
    pub fn drop_before(&mut self, time: Time) {
        while self.nodes.len() > 1 && self.nodes[0].time < time {
            self.nodes.pop_front();
        }
    }

    /// Moves every instant by `delta` (the station's clock mapping moved).
    pub fn shift(&mut self, delta: Time) {
        self.start = self.start.saturating_add(delta);
        for n in self.nodes.iter_mut() {
            n.time = n.time.saturating_add(delta);
        }
    }

    /// Integrates the anchor from its last node to `to` under `wrench`, in
    /// equal RK4 steps of at most `step`, and adds a node there. The
    /// moments follow by Simpson's rule, with `M` at mid-step from its
    /// Hermite interpolant (`M' = M hat(Omega)` at both ends). Returns the
    /// RK4 steps taken.
    pub fn extend(&mut self, wrench: &Wrench, to: Time, step: Time) -> u32 {
        let Some(last) = self.nodes.back().copied() else { return 0 };
        if to <= last.time {
            return 0;
        }
        let seg = to - last.time;
        let step_ns = step.as_nanos().max(1);
        let n = ((seg.as_nanos() + step_ns - 1) / step_ns).max(1);
        let h = seg.as_secs_f64() / n as f64;
        let external =
            ExternalWrench { force_world_n: Vector3::zeros(), torque_body_nm: self.torque_body_nm };
        let accel = wrench.thrust_n / self.model.mass_kg;
        let (mut state, mut moments, mut omega_moments) =
            (last.state, last.thrust_moments, last.omega_moments);
        let mut turned_rad = last.turned_rad;
        let mut s0 = (last.time - self.start).as_secs_f64();
        let torque = wrench.torque_body_nm + self.torque_body_nm;
        let inertia = &self.model.inertia_kg_m2;
        let omega_dot = |w: &Vector3<f64>| self.inertia_inverse * (torque - w.cross(&(inertia * w)));
        for _ in 0..n {
            let next = step_rigid_body(&self.model, &state, wrench, &external, h);
            let (w0, w1) = (state.omega_body_rad_s, next.omega_body_rad_s);
            let w_mid = (w0 + w1) * 0.5 + (omega_dot(&w0) - omega_dot(&w1)) * (h / 8.0);
            turned_rad += (w0.norm() + 4.0 * w_mid.norm() + w1.norm()) * (h / 6.0);
            let (m0, m1) = (state.world_from_body, next.world_from_body);
            let m_dot0 = m0 * hat(&state.omega_body_rad_s);
            let m_dot1 = m1 * hat(&next.omega_body_rad_s);
            let m_mid = (m0 + m1) * 0.5 + (m_dot0 - m_dot1) * (h / 8.0);
            let (sa, sm, sb) = (s0, s0 + 0.5 * h, s0 + h);
            let (mut pa, mut pm, mut pb) = (1.0, 1.0, 1.0);
            for (n, k) in moments.iter_mut().enumerate() {
                *k += (m0.column(2) * pa + m_mid.column(2) * (4.0 * pm) + m1.column(2) * pb)
                    * (accel * h / 6.0);
                if let Some(o) = omega_moments.get_mut(n) {
                    *o += (w0 * pa + w_mid * (4.0 * pm) + w1 * pb) * (h / 6.0);
                }
                pa *= sa;
                pm *= sm;
                pb *= sb;
            }
            state = next;
            s0 = sb;
        }
        self.nodes.push_back(Node { time: to, state, thrust_moments: moments, omega_moments, turned_rad });
        n as u32
    }

    /// The first index in `lo..hi` whose node satisfies `past` (a predicate
    /// false then true along the nodes), or `hi`.
    fn first_in(&self, mut lo: usize, mut hi: usize, past: impl Fn(&Node) -> bool) -> usize {
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            if past(&self.nodes[mid]) {
                hi = mid;
            } else {
                lo = mid + 1;
            }
        }
        lo
    }

    fn node_index(&self, time: Time) -> Option<usize> {
        let i = self.nodes.partition_point(|n| n.time < time);
        self.nodes.get(i).filter(|n| n.time == time).map(|_| i)
    }

    /// The anchor's body rate over the nodes `j..=k` as the quadratic
    /// closest to it in the mean square (from its moments), at the start,
    /// middle and end. Point values would alias what a controller changes
    /// from one command to the next; the fit keeps the smooth part exactly
    /// and averages the rest, whose first-order effect on the deviation
    /// (linear in `Omega_a`) then vanishes.
    fn omega_fit(&self, j: usize, k: usize) -> [Vector3<f64>; 3] {
        let (a, b) = (&self.nodes[j], &self.nodes[k]);
        let h = (b.time - a.time).as_secs_f64();
        let tau = (a.time - self.start).as_secs_f64();
        let d: [Vector3<f64>; 3] = std::array::from_fn(|n| b.omega_moments[n] - a.omega_moments[n]);
        // Mean-square moments over x = (s - t_j) / h in [0, 1].
        let m0 = d[0] / h;
        let m1 = (d[1] - d[0] * tau) / (h * h);
        let m2 = (d[2] - d[1] * (2.0 * tau) + d[0] * (tau * tau)) / (h * h * h);
        // The inverse of the 3x3 Hilbert matrix (the Gram matrix of 1, x, x^2).
        let c0 = m0 * 9.0 - m1 * 36.0 + m2 * 30.0;
        let c1 = m0 * -36.0 + m1 * 192.0 - m2 * 180.0;
        let c2 = m0 * 30.0 - m1 * 180.0 + m2 * 180.0;
        [c0, c0 + c1 * 0.5 + c2 * 0.25, c0 + c1 + c2]
    }

    /// `delta'` at anchor rate `omega_a`.
    fn delta_rate(&self, omega_a: &Vector3<f64>, dtau: &Vector3<f64>, delta: &Vector3<f64>) -> Vector3<f64> {
        let i = &self.model.inertia_kg_m2;
        let w = omega_a + delta;
        self.inertia_inverse * (dtau - w.cross(&(i * w)) + omega_a.cross(&(i * omega_a)))
    }

    /// The anchor's attitude at `t` in `[nodes[j].time, nodes[k].time]`:
    /// Hermite between the nodes around it (`M' = M hat(Omega_a)`).
    fn attitude_at(&self, t: Time, j: usize, k: usize) -> Matrix3<f64> {
        let i = self.first_in(j + 1, k, |n| n.time >= t) - 1;
        let (a, b) = (&self.nodes[i], &self.nodes[i + 1]);
        let h = (b.time - a.time).as_secs_f64();
        let x = if h > 0.0 { (t - a.time).as_secs_f64() / h } else { 0.0 };
        let (ma, mb) = (a.state.world_from_body, b.state.world_from_body);
        let (da, db) = (ma * hat(&a.state.omega_body_rad_s) * h, mb * hat(&b.state.omega_body_rad_s) * h);
        let (x2, x3) = (x * x, x * x * x);
        ma * (2.0 * x3 - 3.0 * x2 + 1.0)
            + da * (x3 - 2.0 * x2 + x)
            + mb * (-2.0 * x3 + 3.0 * x2)
            + db * (x3 - x2)
    }

    /// The state at the node `end` of the vehicle that is at `at_join` at
    /// the node `join`, under the anchored commands, with the disturbance
    /// `external` held (module docs); the deviation in RK4 steps of at most
    /// `step`. Refused when either is not a node, or the deviation is
    /// larger than `MAX_DEVIATION_RAD_S`.
    pub fn carry(
        &self,
        join: Time,
        at_join: &RigidBodyState,
        end: Time,
        external: &ExternalWrench,
        step: Time,
    ) -> Result<RigidBodyState, Miss> {
        let (Some(ig), Some(ik)) = (self.node_index(join), self.node_index(end)) else {
            return Err(Miss::NoNode);
        };
        let (ng, nk) = (&self.nodes[ig], &self.nodes[ik]);
        let dt = (end - join).as_secs_f64();
        let dtau = external.torque_body_nm - self.torque_body_nm;
        let mut delta = at_join.omega_body_rad_s - ng.state.omega_body_rad_s;
        let deviation_rad_s = delta.norm() + (self.inertia_inverse * dtau).norm() * dt;
        // Not finite (a NaN measurement) is refused too.
        if deviation_rad_s.is_nan() || deviation_rad_s > MAX_DEVIATION_RAD_S {
            return Err(Miss::TooFar);
        }
        let mut f = Matrix3::identity();
        // `int (F - I) y ds` and `int (k - s) (F - I) y ds`, anchor frame.
        let (mut dv, mut dx) = (Vector3::zeros(), Vector3::zeros());
        let still = delta == Vector3::zeros() && dtau == Vector3::zeros();
        let mut j = ig;
        while j < ik && !still {
            let (na, t_j) = (&self.nodes[j], self.nodes[j].time);
            // At most `step` long, and turning the anchor by at most
            // MAX_TURN_PER_STEP_RAD: its motion is smooth over the step.
            let (until, turn_limit) = (t_j + step, na.turned_rad + MAX_TURN_PER_STEP_RAD);
            let next = (j + 1)
                .max(self.first_in(j + 1, ik + 1, |n| n.time > until || n.turned_rad > turn_limit) - 1);
            let nb = &self.nodes[next];
            let h = (nb.time - t_j).as_secs_f64();
            let [wa, wm, wb] = self.omega_fit(j, next);
            let (ma, mb) = (na.state.world_from_body, nb.state.world_from_body);
            let mm = self.attitude_at(t_j + Time::from_nanos((nb.time - t_j).as_nanos() / 2), j, next);
            // RK4 on (delta, F), F' = F hat(M delta).
            let d1 = self.delta_rate(&wa, &dtau, &delta);
            let f1 = f * hat(&(ma * delta));
            let delta2 = delta + d1 * (0.5 * h);
            let d2 = self.delta_rate(&wm, &dtau, &delta2);
            let f2 = (f + f1 * (0.5 * h)) * hat(&(mm * delta2));
            let delta3 = delta + d2 * (0.5 * h);
            let d3 = self.delta_rate(&wm, &dtau, &delta3);
            let f3 = (f + f2 * (0.5 * h)) * hat(&(mm * delta3));
            let delta4 = delta + d3 * h;
            let d4 = self.delta_rate(&wb, &dtau, &delta4);
            let f4 = (f + f3 * h) * hat(&(mb * delta4));
            let delta_b = delta + (d1 + d2 * 2.0 + d3 * 2.0 + d4) * (h / 6.0);
            // RK4 keeps F orthonormal to its own order; projected once, at the end.
            let f_b = f + (f1 + f2 * 2.0 + f3 * 2.0 + f4) * (h / 6.0);
            let f_dot_b = f_b * hat(&(mb * delta_b));
            // F - I quadratic over the step: A0 + A1 s + A2 s^2.
            let f_mid = (f + f_b) * 0.5 + (f1 - f_dot_b) * (h / 8.0);
            let identity = Matrix3::identity();
            let (qa, qm, qb) = (f - identity, f_mid - identity, f_b - identity);
            let a1 = (qa * -3.0 + qm * 4.0 - qb) / h;
            let a2 = (qa - qm * 2.0 + qb) * (2.0 / (h * h));
            // Local moments int y (s - t_j)^n ds from Y_n about t_a.
            let tau = (t_j - self.start).as_secs_f64();
            let dy: [Vector3<f64>; 4] = std::array::from_fn(|n| nb.thrust_moments[n] - na.thrust_moments[n]);
            let y0 = dy[0];
            let y1 = dy[1] - dy[0] * tau;
            let y2 = dy[2] - dy[1] * (2.0 * tau) + dy[0] * (tau * tau);
            let y3 = dy[3] - dy[2] * (3.0 * tau) + dy[1] * (3.0 * tau * tau) - dy[0] * (tau * tau * tau);
            let first = qa * y0 + a1 * y1 + a2 * y2;
            let second = qa * y1 + a1 * y2 + a2 * y3;
            dv += first;
            dx += first * (end - t_j).as_secs_f64() - second;
            delta = delta_b;
            f = f_b;
            j = next;
        }
        let w = at_join.world_from_body * ng.state.world_from_body.transpose();
        let gravity = Vector3::new(0.0, 0.0, -GRAVITY_M_S2);
        let c = gravity + external.force_world_n / self.model.mass_kg;
        let (sg, sk) = (&ng.state, &nk.state);
        let thrust_dv = sk.velocity_m_s - sg.velocity_m_s - gravity * dt + dv;
        let thrust_dx = sk.position_m - sg.position_m - sg.velocity_m_s * dt - gravity * (0.5 * dt * dt) + dx;
        Ok(RigidBodyState {
            position_m: at_join.position_m + at_join.velocity_m_s * dt + c * (0.5 * dt * dt) + w * thrust_dx,
            velocity_m_s: at_join.velocity_m_s + c * dt + w * thrust_dv,
            world_from_body: reorthonormalize(&(w * f * sk.world_from_body)),
            omega_body_rad_s: sk.omega_body_rad_s + delta,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_model::frames::world_from_body_from_euler_zyx;

    fn model() -> RigidBodyModel {
        RigidBodyModel::centred(0.468, [4.1e-3, 4.1e-3, 8.8e-3])
    }

    /// A busy command list: thrust and torques change every 2 ms.
    fn wrench_at(k: usize) -> Wrench {
        let t = k as f64 * 0.002;
        Wrench {
            thrust_n: 0.468 * GRAVITY_M_S2 * (1.0 + 0.1 * (3.0 * t).sin() + 0.02 * ((k % 3) as f64 - 1.0)),
            torque_body_nm: Vector3::new(1e-3 * (2.0 * t).sin(), -1e-3 * t.cos(), 5e-4 * ((k % 2) as f64)),
        }
    }

    fn start(omega: Vector3<f64>) -> RigidBodyState {
        RigidBodyState {
            position_m: Vector3::new(1.0, -2.0, 3.0),
            velocity_m_s: Vector3::new(0.5, 0.1, -0.3),
            world_from_body: world_from_body_from_euler_zyx(&Vector3::new(0.3, -0.5, 1.2)),
            omega_body_rad_s: omega,
        }
    }

    /// An anchor from body rate `omega_anchor` at 0 over 1.5 s of commands;
    /// the vehicle `at_join` joins it at 0.5 s and is carried to 1.5 s, and
    /// replayed directly there with the same 1 ms steps.
    fn carried(
        omega_anchor: Vector3<f64>,
        at_join: RigidBodyState,
        external: ExternalWrench,
    ) -> (RigidBodyState, RigidBodyState) {
        let model = model();
        let step = Time::from_millis(1);
        let mut anchor = Anchor::new(&model, &Vector3::zeros(), Time::ZERO, &omega_anchor);
        for k in 0..750 {
            anchor.extend(&wrench_at(k), Time::from_millis(2 * (k as i64 + 1)), step);
        }
        let (join, end) = (Time::from_millis(500), Time::from_millis(1500));
        let mut direct = at_join;
        for k in 250..750 {
            for _ in 0..2 {
                direct = step_rigid_body(&model, &direct, &wrench_at(k), &external, 1e-3);
            }
        }
        let via = anchor.carry(join, &at_join, end, &external, Time::from_millis(50)).expect("carried");
        (via, direct)
    }

    fn anchor_rate_at_join(omega_anchor: Vector3<f64>) -> Vector3<f64> {
        let mut probe = Anchor::new(&model(), &Vector3::zeros(), Time::ZERO, &omega_anchor);
        for k in 0..250 {
            probe.extend(&wrench_at(k), Time::from_millis(2 * (k as i64 + 1)), Time::from_millis(1));
        }
        probe.nodes.back().expect("node").state.omega_body_rad_s
    }

    fn differences(a: &RigidBodyState, b: &RigidBodyState) -> [f64; 4] {
        [
            (a.position_m - b.position_m).norm(),
            (a.velocity_m_s - b.velocity_m_s).norm(),
            (a.world_from_body - b.world_from_body).norm(),
            (a.omega_body_rad_s - b.omega_body_rad_s).norm(),
        ]
    }

    #[test]
    fn a_measurement_on_the_anchor_is_carried_exactly() {
        // The anchor's own body rate at the join, any position, velocity and
        // attitude, a force disturbance: the deviation is zero, so only
        // rounding separates it from the direct replay (1e-11 over 1000
        // steps).
        let omega_anchor = Vector3::new(0.1, -0.2, 0.05);
        let at_join = start(anchor_rate_at_join(omega_anchor));
        let external =
            ExternalWrench { force_world_n: Vector3::new(0.05, -0.03, 0.02), ..Default::default() };
        let (a, b) = carried(omega_anchor, at_join, external);
        for d in differences(&a, &b) {
            assert!(d < 1e-11, "{d}");
        }
    }

    #[test]
    fn a_deviation_is_carried_not_linearised() {
        // Body-rate deviations up to the 0.05 rad/s carried and torque
        // changes to 1e-5 N m over 1 s: the deviation's 50 ms steps keep
        // the position within 1e-8 m of the direct 1 ms replay (rounding
        // and the steps' fourth order; issue 15 asks 1 mm), while ignoring
        // the deviation would miss by far more.
        let omega_anchor = Vector3::new(0.1, -0.2, 0.05);
        let omega_join = anchor_rate_at_join(omega_anchor);
        for (dw, dtau) in [(1e-3, 0.0), (0.0, 1e-5), (1e-2, 1e-5), (3e-2, 1e-5)] {
            let external = ExternalWrench {
                force_world_n: Vector3::new(0.05, -0.03, 0.02),
                torque_body_nm: Vector3::new(dtau, -dtau, 0.5 * dtau),
            };
            let at_join = start(omega_join + Vector3::new(dw, 0.5 * dw, -dw));
            let (a, b) = carried(omega_anchor, at_join, external);
            let [dp, dv, dr, dwk] = differences(&a, &b);
            eprintln!(
                "dw {dw} dtau {dtau}: position {dp:.2e} velocity {dv:.2e} attitude {dr:.2e} rate {dwk:.2e}"
            );
            assert!(dp < 1e-8 && dv < 1e-8 && dr < 1e-8 && dwk < 1e-8, "dw {dw} dtau {dtau}");
            // Without the deviation: the vehicle's own state on the anchor.
            let (ignored, _) = carried(omega_anchor, start(omega_join), ExternalWrench::default());
            let missed = (ignored.position_m - b.position_m).norm();
            assert!(missed > 100.0 * dp.max(1e-7), "{missed} against {dp}");
        }
    }

    #[test]
    fn a_changed_command_truncates_and_a_missing_node_is_refused() {
        let model = model();
        let step = Time::from_millis(1);
        let mut anchor = Anchor::new(&model, &Vector3::zeros(), Time::ZERO, &Vector3::zeros());
        for k in 0..10 {
            anchor.extend(&wrench_at(k), Time::from_millis(2 * (k as i64 + 1)), step);
        }
        assert_eq!(anchor.end(), Time::from_millis(20));
        assert!(anchor.truncate_after(Time::from_millis(11)));
        assert_eq!(anchor.end(), Time::from_millis(10));
        let s = start(Vector3::zeros());
        let none = ExternalWrench::default();
        assert!(anchor.carry(Time::from_millis(4), &s, Time::from_millis(10), &none, step).is_ok());
        // 5 ms is not an apply time; 12 ms is no longer integrated.
        let missing = Err(Miss::NoNode);
        assert_eq!(anchor.carry(Time::from_millis(5), &s, Time::from_millis(10), &none, step), missing);
        assert_eq!(anchor.carry(Time::from_millis(4), &s, Time::from_millis(12), &none, step), missing);
        // A deviation past the limit is refused: 0.06 rad/s.
        let fast = RigidBodyState { omega_body_rad_s: Vector3::new(0.06, 0.0, 0.0), ..s };
        assert_eq!(
            anchor.carry(Time::from_millis(4), &fast, Time::from_millis(10), &none, step),
            Err(Miss::TooFar)
        );
        anchor.drop_before(Time::from_millis(6));
        assert_eq!(anchor.carry(Time::from_millis(4), &s, Time::from_millis(10), &none, step), missing);
        assert!(!anchor.truncate_after(Time::from_millis(1)));
        // A different model, or an anchor older than 5 s, is not used.
        assert!(anchor.serves(&model, Time::from_millis(6)));
        assert!(!anchor.serves(&RigidBodyModel::centred(0.5, [4.1e-3, 4.1e-3, 8.8e-3]), Time::from_millis(6)));
        assert!(!anchor.serves(&model, Time::from_millis(5_001)));
    }
}
