//! Stability certificate of the chapter-5 predictor for configured gains and
//! delays (SPEC 5.1 and section 9 item 5).
//!
//! Two tests are reported:
//! - Proposition 5.2, (5.36): `lambda_m(K) - lambda_m(K^2) sqrt(q) tau -
//!   lambda_m(K) gamma tau - gamma > 0`, with `gamma = gamma_1 + gamma_2`,
//!   `gamma_1` of (5.14) from the rate bound and `gamma_2 = max(1, 5 U_bar)`
//!   of (5.35). Only sufficient and very conservative: `gamma >= 2`, so it
//!   fails for table 5.1 (`lambda_m(K) = 2`) at any delay.
//! - The exact bound of the linearised error dynamics: each channel is
//!   `e' = -k e(t - tau)` (plus cascade terms that do not change the
//!   spectrum), stable iff `0 < k tau < pi/2`, so `tau_max = pi / (2 k)`.
//!
//! The verdict [`Certificate::ok`] is the exact bound.
//!
//! The exact bound assumes the predictor's model is the plant's. With
//! `model = "rigid_body"` it is, for a rigid body with its CG at O. With
//! `model = "thesis"` ((5.6) as written, the small-angle model (1.3)) it is
//! only for a plant that follows (1.3) (`vehicle.rotation = "thesis_euler"`):
//! against a rigid body (1.3)'s error, of the size of the tilt, drives the
//! error dynamics, and ch5-regulation's pi/4 start with table 5.1's gains
//! and the thesis's backstepping settles at 0.14 s each way (`k tau` 1.12)
//! and diverges from 0.15 s (`k tau` 1.2), well inside `pi/2`. For that model
//! the limit is [`THESIS_MODEL_K_TAU_MAX`], a measured margin, not a proof.

use crate::predictors::{Ch5Gains, Ch5Model};
use std::f64::consts::{E, PI};
use std::fmt;
use teleop_model::frames::GRAVITY_M_S2;
use teleop_protocol::NominalParams;

/// Largest `k tau` certified for `model = "thesis"` against a rigid body:
/// about 10 % below the 1.12 that ch5-regulation was measured to settle at
/// (see the module comment).
pub const THESIS_MODEL_K_TAU_MAX: f64 = 1.0;

/// The largest `k tau` the certificate accepts for a predictor model:
/// `pi / 2` (the exact bound) for `rigid_body`, [`THESIS_MODEL_K_TAU_MAX`]
/// for `thesis`.
pub fn k_tau_limit(model: Ch5Model) -> f64 {
    match model {
        Ch5Model::RigidBody => PI / 2.0,
        Ch5Model::Thesis => THESIS_MODEL_K_TAU_MAX,
    }
}

const CHANNELS: [&str; 12] =
    ["phi", "q_phi", "theta", "q_theta", "psi", "q_psi", "x", "q_x", "y", "q_y", "z", "q_z"];

/// The bounds Proposition 5.2 assumes (Assumptions 3 and 4).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prop52Bounds {
    /// Bound on each Euler rate `|q_phi|, |q_theta|, |q_psi|` [rad/s].
    pub rate_bound_rad_s: f64,
    /// `U_bar`, bound on `|U1|` [N].
    pub thrust_bound_n: f64,
    /// Razumikhin's `q > 1`; the margin is largest as `q -> 1`, so `q = 1`
    /// gives the most favourable (limit) value.
    pub q: f64,
}

impl Prop52Bounds {
    /// 2 rad/s on the rates, `U_bar = 2 m g`, `q = 1` (the limit).
    pub fn default_for(nominal: &NominalParams) -> Prop52Bounds {
        Prop52Bounds { rate_bound_rad_s: 2.0, thrust_bound_n: 2.0 * nominal.mass_kg * GRAVITY_M_S2, q: 1.0 }
    }
}

/// One channel of the exact bound.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelBound {
    pub name: &'static str,
    pub k: f64,
    /// `k tau`.
    pub k_tau: f64,
    /// `k_tau_limit / k` [s] (`pi / (2 k)` for the rigid-body model).
    pub tau_max_s: f64,
    pub stable: bool,
}

/// Terms and verdicts for one set of gains and delays.
#[derive(Debug, Clone, PartialEq)]
pub struct Certificate {
    pub forward_delay_s: f64,
    pub backward_delay_s: f64,
    /// `tau = tau_f + tau_b` [s].
    pub total_delay_s: f64,
    /// The predictor's model, which sets the accepted `k tau`.
    pub model: Ch5Model,
    pub channels: Vec<ChannelBound>,
    /// Smallest `tau_max` over the channels [s].
    pub tau_max_s: f64,
    /// `gamma_1` of (5.14).
    pub gamma_1: f64,
    /// `gamma_2 = max(1, 5 U_bar)` of (5.35).
    pub gamma_2: f64,
    pub gamma: f64,
    pub lambda_min_k: f64,
    pub lambda_min_k2: f64,
    /// Left-hand side of (5.36); positive means Proposition 5.2 holds.
    pub prop52_margin: f64,
    pub bounds: Prop52Bounds,
}

impl Certificate {
    /// The verdict: every channel within the exact bound.
    pub fn ok(&self) -> bool {
        self.channels.iter().all(|c| c.stable)
    }

    /// Whether Proposition 5.2's sufficient condition holds.
    pub fn prop52_ok(&self) -> bool {
        self.prop52_margin > 0.0
    }
}

/// The certificate for `gains` at the given delays and nominal inertia, for
/// a predictor with `model`.
pub fn certify(
    gains: &Ch5Gains,
    model: Ch5Model,
    forward_delay_s: f64,
    backward_delay_s: f64,
    nominal: &NominalParams,
    bounds: &Prop52Bounds,
) -> Certificate {
    let tau = forward_delay_s + backward_delay_s;
    let limit = k_tau_limit(model);
    let channels: Vec<ChannelBound> = gains
        .k
        .iter()
        .zip(CHANNELS)
        .map(|(&k, name)| {
            let k_tau = k * tau;
            ChannelBound {
                name,
                k,
                k_tau,
                tau_max_s: if k > 0.0 { limit / k } else { 0.0 },
                stable: k.is_finite() && k > 0.0 && tau.is_finite() && k_tau < limit,
            }
        })
        .collect();
    let tau_max_s = channels.iter().map(|c| c.tau_max_s).fold(f64::INFINITY, f64::min);
    // (5.14): a_1 = max a|q_psi|, a_2 = max a|q_theta|, ... with one bound on all rates.
    let [ix, iy, iz] = nominal.inertia_diag_kg_m2;
    let q_max = bounds.rate_bound_rad_s;
    let (a, b, c) = (((iy - iz) / ix).abs(), ((iz - ix) / iy).abs(), ((ix - iy) / iz).abs());
    let (a1, a2, b1, b2, c1, c2) = (a * q_max, a * q_max, b * q_max, b * q_max, c * q_max, c * q_max);
    let gamma_1 = (1.0 + b1 + c1).max(1.0 + a1 + c2).max(1.0 + a2 + b2);
    let gamma_2 = (5.0 * bounds.thrust_bound_n).max(1.0);
    let gamma = gamma_1 + gamma_2;
    let lambda_min_k = gains.k.iter().copied().fold(f64::INFINITY, f64::min);
    let lambda_min_k2 = gains.k.iter().map(|k| k * k).fold(f64::INFINITY, f64::min);
    let prop52_margin =
        lambda_min_k - lambda_min_k2 * bounds.q.sqrt() * tau - lambda_min_k * gamma * tau - gamma;
    Certificate {
        forward_delay_s,
        backward_delay_s,
        total_delay_s: tau,
        model,
        channels,
        tau_max_s,
        gamma_1,
        gamma_2,
        gamma,
        lambda_min_k,
        lambda_min_k2,
        prop52_margin,
        bounds: *bounds,
    }
}

/// Gains for a total delay `tau_s` at the best-damped point `k tau = 1/e`
/// (every channel; see [`Ch5Gains::auto`]).
pub fn auto_gains(tau_s: f64) -> Ch5Gains {
    Ch5Gains::auto(tau_s)
}

impl fmt::Display for Certificate {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "Chapter-5 predictor certificate: tau_f = {:.4} s, tau_b = {:.4} s, tau = {:.4} s",
            self.forward_delay_s, self.backward_delay_s, self.total_delay_s
        )?;
        writeln!(
            f,
            "{:<8} {:>9} {:>9} {:>12} {:>8}",
            "channel", "k [1/s]", "k tau", "tau_max [s]", "stable"
        )?;
        for c in &self.channels {
            writeln!(
                f,
                "{:<8} {:>9.4} {:>9.4} {:>12.4} {:>8}",
                c.name,
                c.k,
                c.k_tau,
                c.tau_max_s,
                if c.stable { "yes" } else { "NO" }
            )?;
        }
        match self.model {
            Ch5Model::RigidBody => writeln!(
                f,
                "exact bound, rigid-body model (k tau < pi/2 = {:.4}; best damping at 1/e = {:.4}): \
                 tau_max = {:.4} s -> {}",
                PI / 2.0,
                1.0 / E,
                self.tau_max_s,
                if self.ok() { "OK" } else { "FAIL" }
            )?,
            Ch5Model::Thesis => writeln!(
                f,
                "thesis model (1.3): against a rigid body its model error drives the error dynamics, so \
                 k tau < {:.4} (a measured margin; pi/2 holds only for a plant that follows (1.3)): \
                 tau_max = {:.4} s -> {}",
                THESIS_MODEL_K_TAU_MAX,
                self.tau_max_s,
                if self.ok() { "OK" } else { "FAIL" }
            )?,
        }
        writeln!(
            f,
            "Proposition 5.2 (5.36), |q| <= {} rad/s, U_bar = {:.3} N, q = {}: lambda_m(K) = {:.4}, \
             lambda_m(K^2) = {:.4}, gamma_1 = {:.4}, gamma_2 = {:.4}, gamma = {:.4}, margin = {:.4} -> {}",
            self.bounds.rate_bound_rad_s,
            self.bounds.thrust_bound_n,
            self.bounds.q,
            self.lambda_min_k,
            self.lambda_min_k2,
            self.gamma_1,
            self.gamma_2,
            self.gamma,
            self.prop52_margin,
            if self.prop52_ok() { "holds" } else { "fails (sufficient only)" }
        )?;
        write!(f, "verdict: {}", if self.ok() { "OK" } else { "REFUSED" })
    }
}
