//! Membrane viscosity as a standard linear solid (Li & Zhang 2019; Guglietta et al. 2023 §2.2;
//! docs/design.md §3).
//!
//! A pure Kelvin–Voigt dashpot σ_v = 2μ_m e (μ_s = μ_d = μ_m, e the surface rate of strain)
//! coupled explicitly to LB is unstable at large μ_m. An artificial spring E_M in series with the
//! dashpot (a Maxwell branch, relaxation time t_M = μ_m/E_M), in parallel with the elastic law,
//! removes the instability. Per face, in reference-frame (pulled-back, upper-convected) form,
//! which is objective because rigid rotations leave C unchanged:
//!
//!   S_M + t_M Ṡ_M = μ_m J C⁻¹ Ċ C⁻¹,
//!
//! S_M the Maxwell branch's second Piola–Kirchhoff stress. As t_M → 0 this is Kelvin–Voigt:
//! with 2e = F⁻ᵀ Ċ F⁻¹ (tangent plane) the Cauchy tension J⁻¹ F S_M Fᵀ equals 2μ_m e.
//!
//! **Time step** (exact for a rate constant over the step): with a = e^{−Δt/t_M},
//! C_mid = (C_prev + C)/2, J_mid = √det C_mid,
//!
//!   S_M ← a S_M + (1 − a) μ_m J_mid C_mid⁻¹ ((C − C_prev)/Δt) C_mid⁻¹,   C_prev ← C,
//!
//! and the viscous first Piola–Kirchhoff stress is P_M = F S_M, turned into nodal forces by
//! [`super::law::pk1_to_nodal_forces`] and kept apart from the elastic ones. Kelvin–Voigt
//! (t_M = 0, `e_m = None`) gives a = 0.
//!
//! The per-face state ([`MaxwellState`]: S_M and C_prev) is part of a checkpoint:
//! [`export_states`] / [`import_states`] flatten it to `Vec<f64>` (6 numbers per face).

use super::tensor::{Lanes, Real, Sym2, LANES};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Parameters of the Maxwell branch.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Viscosity {
    /// Membrane viscosity μ_m (μ_s = μ_d = μ_m); 0 switches viscosity off.
    pub mu_m: f64,
    /// Spring modulus E_M of the Maxwell branch; `None` = infinitely stiff = Kelvin–Voigt.
    pub e_m: Option<f64>,
}

impl Viscosity {
    /// No membrane viscosity.
    pub const NONE: Viscosity = Viscosity {
        mu_m: 0.0,
        e_m: None,
    };

    /// Whether there is any viscous stress at all (μ_m > 0).
    pub fn is_active(&self) -> bool {
        self.mu_m > 0.0
    }

    /// Relaxation time t_M = μ_m / E_M (0 in the Kelvin–Voigt limit).
    pub fn relaxation_time(&self) -> f64 {
        match self.e_m {
            Some(e) => self.mu_m / e,
            None => 0.0,
        }
    }

    /// Gain (1 − a) μ_m / Δt of one step, a = [`Viscosity::decay`].
    pub fn gain(&self, dt: f64) -> f64 {
        (1.0 - self.decay(dt)) * self.mu_m / dt
    }

    /// Decay factor a = e^{−Δt/t_M} of one step (0 for Kelvin–Voigt).
    pub fn decay(&self, dt: f64) -> f64 {
        let t = self.relaxation_time();
        if t > 0.0 {
            (-dt / t).exp()
        } else {
            0.0
        }
    }
}

/// Per-face state of the Maxwell branch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MaxwellState {
    /// Maxwell stress S_M (second Piola–Kirchhoff, reference frame).
    pub s_m: Sym2,
    /// C at the previous step.
    pub c_prev: Sym2,
}

impl MaxwellState {
    /// Unstressed state whose history starts at `c`.
    pub fn at_rest(c: Sym2) -> Self {
        MaxwellState {
            s_m: Sym2::ZERO,
            c_prev: c,
        }
    }
}

/// The Maxwell states of `LANES` consecutive faces, structure of arrays: the layout the force
/// loop reads and writes. A capsule's faces occupy ⌈F/LANES⌉ blocks; lanes past the last face
/// are padding (ignored).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MaxwellLanes {
    /// S_M per lane.
    pub s_m: Sym2<Lanes>,
    /// C_prev per lane.
    pub c_prev: Sym2<Lanes>,
}

impl MaxwellLanes {
    /// The state of lane `l`.
    #[inline]
    pub fn get(&self, l: usize) -> MaxwellState {
        MaxwellState {
            s_m: self.s_m.lane(l),
            c_prev: self.c_prev.lane(l),
        }
    }
    /// Sets the state of lane `l`.
    #[inline]
    pub fn set(&mut self, l: usize, s: MaxwellState) {
        self.s_m.xx.0[l] = s.s_m.xx;
        self.s_m.xy.0[l] = s.s_m.xy;
        self.s_m.yy.0[l] = s.s_m.yy;
        self.c_prev.xx.0[l] = s.c_prev.xx;
        self.c_prev.xy.0[l] = s.c_prev.xy;
        self.c_prev.yy.0[l] = s.c_prev.yy;
    }
}

/// Groups per-face states into [`MaxwellLanes`] blocks (the last one padded with copies of the
/// last state).
pub fn to_lanes(states: &[MaxwellState]) -> Vec<MaxwellLanes> {
    states
        .chunks(LANES)
        .map(|c| {
            let at = |l: usize| c[l.min(c.len() - 1)];
            MaxwellLanes {
                s_m: Sym2::gather(|l| at(l).s_m),
                c_prev: Sym2::gather(|l| at(l).c_prev),
            }
        })
        .collect()
}

/// The first `faces` per-face states held in `blocks`.
pub fn from_lanes(blocks: &[MaxwellLanes], faces: usize) -> Vec<MaxwellState> {
    (0..faces)
        .map(|f| blocks[f / LANES].get(f % LANES))
        .collect()
}

/// Kelvin–Voigt target stress μ_m J C⁻¹ Ċ C⁻¹ for a given C and Ċ.
#[inline]
pub fn kelvin_voigt_stress(mu_m: f64, c: Sym2, c_dot: Sym2) -> Sym2 {
    let ci = c.inverse();
    ci.sandwich(c_dot).scale(mu_m * c.det().sqrt())
}

/// One exact exponential step of the Maxwell branch (module docs), as a pure function of the
/// previous S_M and C_prev and the current C: returns the new S_M. `decay` = a =
/// [`Viscosity::decay`]`(dt)` and `gain` = (1 − a) μ_m / Δt ([`Viscosity::gain`]) are
/// precomputed per step. Uses J C⁻¹ ΔC C⁻¹ = adj(C) ΔC adj(C) / (det C)^{3/2} at C = C_mid.
#[inline(always)]
pub fn maxwell_update<T: Real>(
    gain: T,
    decay: T,
    s_m: Sym2<T>,
    c_prev: Sym2<T>,
    c: Sym2<T>,
) -> Sym2<T> {
    s_m.scale(decay) + maxwell_increment(gain, c_prev, c)
}

/// The part of [`maxwell_update`] that the step adds to the decayed stress:
/// (1 − a) μ_m J_mid C_mid⁻¹ ((C − C_prev)/Δt) C_mid⁻¹, from `gain` = (1 − a) μ_m / Δt. The
/// single-precision force pass computes it in f32 and adds it to a·S_M in f64, so that the
/// stored state keeps its memory in f64.
#[inline(always)]
pub fn maxwell_increment<T: Real>(gain: T, c_prev: Sym2<T>, c: Sym2<T>) -> Sym2<T> {
    let c_mid = (c_prev + c).scale(T::splat(0.5));
    let dc = c - c_prev;
    let det = c_mid.det();
    let k = gain / (det * det.sqrt());
    c_mid.adjugate().sandwich(dc).scale(k)
}

/// [`maxwell_update`] on a stored [`MaxwellState`]: advances it to C and returns the new S_M.
#[inline]
pub fn maxwell_step(gain: f64, decay: f64, state: &mut MaxwellState, c: Sym2) -> Sym2 {
    state.s_m = maxwell_update(gain, decay, state.s_m, state.c_prev, c);
    state.c_prev = c;
    state.s_m
}

/// Malformed checkpoint data.
#[derive(Debug, Error, PartialEq)]
pub enum StateError {
    /// Wrong number of values.
    #[error("Maxwell state has {got} values, expected {expected} (6 per face)")]
    Length {
        /// Values given.
        got: usize,
        /// Values expected.
        expected: usize,
    },
    /// NaN or infinity.
    #[error("Maxwell state value {0} is not finite")]
    NonFinite(usize),
}

/// Flattens states to `[S_xx, S_xy, S_yy, Cprev_xx, Cprev_xy, Cprev_yy]` per face.
pub fn export_states(states: &[MaxwellState]) -> Vec<f64> {
    states
        .iter()
        .flat_map(|s| s.s_m.to_array().into_iter().chain(s.c_prev.to_array()))
        .collect()
}

/// Inverse of [`export_states`]; `faces` is the expected number of faces.
pub fn import_states(data: &[f64], faces: usize) -> Result<Vec<MaxwellState>, StateError> {
    if data.len() != 6 * faces {
        return Err(StateError::Length {
            got: data.len(),
            expected: 6 * faces,
        });
    }
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(StateError::NonFinite(i));
    }
    Ok(data
        .chunks_exact(6)
        .map(|c| MaxwellState {
            s_m: Sym2::new(c[0], c[1], c[2]),
            c_prev: Sym2::new(c[3], c[4], c[5]),
        })
        .collect())
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    /// Uniaxial extension at constant true rate ε̇ along the first reference axis:
    /// C = diag(e^{2ε̇t}, 1). The continuous ODE S + t_M Ṡ = T0 e^{−ε̇t}, T0 = 2μ_m ε̇, has
    /// S = T0 (e^{−ε̇t} − e^{−t/t_M})/(1 − ε̇ t_M); the Cauchy tension λ S tends to 2μ_m ε̇ with
    /// time constant t_M.
    #[test]
    fn membrane_maxwell_face_extension_matches_analytic() {
        let (mu, tm, rate, dt) = (2.0, 10.0, 1e-4, 0.05);
        let v = Viscosity {
            mu_m: mu,
            e_m: Some(mu / tm),
        };
        let (a, g) = (v.decay(dt), v.gain(dt));
        let mut st = MaxwellState::at_rest(Sym2::IDENTITY);
        let t0 = 2.0 * mu * rate;
        let mut max_err: f64 = 0.0;
        for n in 1..=(5.0 * tm / dt) as usize {
            let t = n as f64 * dt;
            let lam = (rate * t).exp();
            let s = maxwell_step(g, a, &mut st, Sym2::new(lam * lam, 0.0, 1.0));
            let exact = t0 * ((-rate * t).exp() - (-t / tm).exp()) / (1.0 - rate * tm);
            max_err = max_err.max((s.xx - exact).abs() / t0);
            assert!(s.xy.abs() < 1e-18 && s.yy.abs() < 1e-18);
            if (t - tm).abs() < 0.5 * dt {
                let sigma = lam * s.xx / t0;
                assert!((sigma - (1.0 - (-1f64).exp())).abs() < 2e-3, "{sigma}");
            }
        }
        assert!(max_err < 1e-5, "max rel err {max_err}");
        let sigma = (rate * 5.0 * tm).exp() * st.s_m.xx / t0;
        assert!((sigma - (1.0 - (-5f64).exp())).abs() < 5e-3, "{sigma}");
    }

    /// With a = 0 one step gives μ_m J C⁻¹ Ċ C⁻¹ at mid-step, as [`kelvin_voigt_stress`].
    #[test]
    fn membrane_maxwell_kelvin_voigt_step() {
        let v = Viscosity {
            mu_m: 1.7,
            e_m: None,
        };
        let dt = 0.3;
        let (c0, c1) = (Sym2::new(1.2, 0.1, 0.9), Sym2::new(1.25, 0.08, 0.93));
        let mut st = MaxwellState::at_rest(c0);
        let s = maxwell_step(v.gain(dt), v.decay(dt), &mut st, c1);
        let want = kelvin_voigt_stress(1.7, (c0 + c1).scale(0.5), (c1 - c0).scale(1.0 / dt));
        assert!((s - want).max_abs() < 1e-14 * want.max_abs());
        assert_eq!(st.c_prev, c1);
    }

    #[test]
    fn membrane_maxwell_state_round_trip() {
        let s = vec![
            MaxwellState {
                s_m: Sym2::new(1.0, 2.0, 3.0),
                c_prev: Sym2::new(4.0, 5.0, 6.0),
            };
            3
        ];
        let d = export_states(&s);
        assert_eq!(d.len(), 18);
        assert_eq!(import_states(&d, 3).unwrap(), s);
        assert!(import_states(&d, 2).is_err());
        let mut bad = d.clone();
        bad[4] = f64::NAN;
        assert_eq!(import_states(&bad, 3), Err(StateError::NonFinite(4)));
    }
}
