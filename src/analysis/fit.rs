//! Transient fit of the Taylor deformation: the damped-oscillator response of Guglietta et al.
//! (2023), Eq. (eq:fit), `docs/design.md` §5 "Transient fit":
//!
//! ```text
//! D(t) = D̄ [1 − exp(−t/t_L) cos(ω t)],        t already in units of t* = μR/k_S
//! ```
//!
//! fitted to samples (t_k, D_k) by Levenberg–Marquardt (Marquardt's diagonal scaling), with
//! the standard errors of the linearised model, cov = s² (JᵀJ)⁻¹ with s² = SSR/(n − 3).
//!
//! Robustness:
//! - The model is linear in D̄, so starting points come from a grid over (t_L, ω) on which D̄
//!   is eliminated exactly (variable projection); the grid holds ω = 0, the frequency given by
//!   the zero crossings of D − D̄₀ and a log-spaced range up to the sampling's Nyquist
//!   frequency, and t_L values around the time at which D first reaches (1 − 1/e) D̄₀, with
//!   D̄₀ the late-time mean. The best grid points start LM runs; the lowest SSR wins.
//! - t_L is optimised as ln t_L (kept positive) within a wide bracket of the sampled times.
//! - The model is even in ω; the reported ω is |ω| ≥ 0.
//! - Where JᵀJ is singular or too ill-conditioned to invert (e.g. ω = 0 exactly, where the
//!   model is flat to first order in ω, or a decay faster than the first sample), each
//!   parameter's error is instead the half-width over which SSR rises by s² with the other two
//!   held at the optimum, capped at the parameter's scan range. Errors are never NaN.
//! - Limitation: at ω ≈ 0 (strongly damped, ω ≲ σ_ω) the model depends on ω only through
//!   ω², so the linearised σ_ω understates the uncertainty of ω (and a noisy fit may report a
//!   small spurious ω several σ_ω from 0); D̄ and t_L keep reliable errors there. Read such an
//!   ω as "no oscillation resolved within the loading time" (ω t_L ≲ 1).
//! - Degenerate input (too few points or distinct times, non-finite values, constant data)
//!   is a [`FitError`], never a panic.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Fewest samples accepted: s² = SSR/(n − 3) needs n ≥ 4.
pub const MIN_POINTS: usize = 4;

/// Result of [`fit_transient`]. `t_l` and `omega` are in units of t* and 1/t* like the input
/// times; the `_err` fields are one standard error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TransientFit {
    pub d_bar: f64,
    pub t_l: f64,
    /// Angular frequency, always ≥ 0 (the model is even in ω).
    pub omega: f64,
    pub d_bar_err: f64,
    pub t_l_err: f64,
    pub omega_err: f64,
    /// √(SSR/n): root-mean-square residual of the fit, in units of D.
    pub residual_rms: f64,
    pub n_points: usize,
    /// Whether Levenberg–Marquardt met its tolerance (rather than its iteration limit or a
    /// bound on t_L).
    pub converged: bool,
}

impl TransientFit {
    /// The fitted curve at time `t` (units of t*).
    pub fn eval(&self, t: f64) -> f64 {
        transient_model(t, self.d_bar, self.t_l, self.omega)
    }
}

/// D̄ [1 − exp(−t/t_L) cos(ω t)].
pub fn transient_model(t: f64, d_bar: f64, t_l: f64, omega: f64) -> f64 {
    d_bar * (1.0 - (-t / t_l).exp() * (omega * t).cos())
}

/// Largest relative error of D̄ and of t_L for a fit to be reported as converged.
pub const MAX_RELATIVE_ERROR: [f64; 2] = [0.1, 0.5];

/// Largest |D(0)|/D̄ for which the model's D(0) = 0 holds.
pub const MAX_START_DEFORMATION: f64 = 0.1;

/// The reasons not to trust a fit of D(t) sampled at `times` (units of t*), empty when there
/// are none: Levenberg–Marquardt did not meet its tolerance (or t_L sits on its bound); an
/// error is not finite; D̄ or t_L has a relative error above [`MAX_RELATIVE_ERROR`]; ω is
/// uncertain by more than half a turn over the run (σ_ω·T > π); the loading time exceeds the
/// run (t_L > T), so D̄ is an extrapolation; or the capsule did not start spherical
/// (|D(0)| > 0.1 D̄: the model assumes D(0) = 0).
pub fn doubts(f: &TransientFit, times: &[f64], values: &[f64]) -> Vec<String> {
    let mut out = Vec::new();
    if !f.converged {
        out.push("Levenberg–Marquardt did not meet its tolerance (or t_L is at its bound)".into());
    }
    let errs = [f.d_bar_err, f.t_l_err, f.omega_err];
    if errs.iter().any(|e| !e.is_finite()) {
        out.push(format!("an error is not finite: {errs:?}"));
    }
    let (lo, hi) = times
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &t| {
            (a.min(t), b.max(t))
        });
    let span = hi - lo;
    for (name, v, e, max) in [
        ("D̄", f.d_bar, f.d_bar_err, MAX_RELATIVE_ERROR[0]),
        ("t_L", f.t_l, f.t_l_err, MAX_RELATIVE_ERROR[1]),
    ] {
        if e > max * v.abs() {
            out.push(format!(
                "{name} = {v:.4} ± {e:.2e}: relative error above {:.0} %",
                100.0 * max
            ));
        }
    }
    if f.omega_err * span > std::f64::consts::PI {
        out.push(format!(
            "ω = {:.4} ± {:.2e}: uncertain by more than half a turn over the run ({span:.3} t*)",
            f.omega, f.omega_err
        ));
    }
    if f.t_l > span {
        out.push(format!(
            "t_L = {:.4} exceeds the run ({span:.3} t*): the loading is not resolved and D̄ is an extrapolation",
            f.t_l
        ));
    }
    let first = times
        .iter()
        .zip(values)
        .min_by(|a, b| a.0.total_cmp(b.0))
        .map(|(_, &v)| v);
    if let Some(d0) = first {
        if d0.abs() > MAX_START_DEFORMATION * f.d_bar.abs() {
            out.push(format!(
                "D(0) = {d0:.4} against D̄ = {:.4}: the capsule does not start spherical, and the model assumes D(0) = 0",
                f.d_bar
            ));
        }
    }
    out
}

/// Why a fit could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    #[error("times and values differ in length ({times} times, {values} values)")]
    LengthMismatch { times: usize, values: usize },
    #[error("too few samples for a 3-parameter fit: {n} (need at least {min})")]
    TooFewPoints { n: usize, min: usize },
    #[error("too few distinct sample times: {n} (need at least {min})")]
    TooFewDistinctTimes { n: usize, min: usize },
    #[error("sample {index} is not finite (t = {t}, D = {value})")]
    NonFinite { index: usize, t: f64, value: f64 },
    #[error("the data are constant (D = {value}): no transient to fit")]
    ConstantData { value: f64 },
    #[error("the late-time mean of D is zero: D̄, t_L and ω cannot be identified")]
    ZeroSignal,
}

/// Settings of the Levenberg–Marquardt iteration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitOptions {
    /// Iteration limit of each LM run (one per starting point).
    pub max_iterations: usize,
    /// Relative step size (and relative SSR decrease) below which a run has converged.
    pub tolerance: f64,
    /// How many of the best grid points start an LM run.
    pub starts: usize,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            max_iterations: 500,
            tolerance: 1e-12,
            starts: 6,
        }
    }
}

/// Fits D(t) = D̄[1 − exp(−t/t_L) cos(ωt)] to `(times[k], values[k])` with the default
/// [`FitOptions`]. Times are in units of t*, in any order.
pub fn fit_transient(times: &[f64], values: &[f64]) -> Result<TransientFit, FitError> {
    fit_transient_with(times, values, &FitOptions::default())
}

/// [`fit_transient`] with explicit options.
pub fn fit_transient_with(
    times: &[f64],
    values: &[f64],
    options: &FitOptions,
) -> Result<TransientFit, FitError> {
    let problem = Problem::new(times, values)?;
    let starts = problem.starting_points(options.starts.max(1));
    let mut best: Option<LmResult> = None;
    for start in starts {
        let run = problem.levenberg_marquardt(start, options);
        if best.as_ref().is_none_or(|b| run.ssr < b.ssr) {
            best = Some(run);
        }
    }
    let best = best.expect("starting_points always returns at least one start");
    Ok(problem.finish(best))
}

/// Parameters during the iteration: (D̄, ln t_L, ω).
type Params = Vector3<f64>;

struct LmResult {
    p: Params,
    ssr: f64,
    converged: bool,
}

struct Problem<'a> {
    t: &'a [f64],
    d: &'a [f64],
    /// Bracket of ln t_L.
    ln_tl_min: f64,
    ln_tl_max: f64,
    /// Smallest positive spacing of the sorted distinct times, and the sampled span.
    dt_min: f64,
    span: f64,
    d_bar0: f64,
    /// Scale of the data (max |D|), for tolerances.
    scale: f64,
}

impl<'a> Problem<'a> {
    fn new(t: &'a [f64], d: &'a [f64]) -> Result<Self, FitError> {
        if t.len() != d.len() {
            return Err(FitError::LengthMismatch {
                times: t.len(),
                values: d.len(),
            });
        }
        if t.len() < MIN_POINTS {
            return Err(FitError::TooFewPoints {
                n: t.len(),
                min: MIN_POINTS,
            });
        }
        if let Some(index) = (0..t.len()).find(|&k| !t[k].is_finite() || !d[k].is_finite()) {
            return Err(FitError::NonFinite {
                index,
                t: t[index],
                value: d[index],
            });
        }
        let mut sorted: Vec<f64> = t.to_vec();
        sorted.sort_by(f64::total_cmp);
        sorted.dedup();
        if sorted.len() < MIN_POINTS {
            return Err(FitError::TooFewDistinctTimes {
                n: sorted.len(),
                min: MIN_POINTS,
            });
        }
        let t_first = sorted[0];
        let t_last = sorted[sorted.len() - 1];
        let span = t_last - t_first;
        let dt_min = sorted
            .windows(2)
            .map(|w| w[1] - w[0])
            .fold(f64::INFINITY, f64::min);

        let scale = d.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let mean = d.iter().sum::<f64>() / d.len() as f64;
        let spread = d.iter().fold(0.0_f64, |m, v| m.max((v - mean).abs()));
        if spread <= 1e-12 * scale.max(f64::MIN_POSITIVE) || scale == 0.0 {
            return Err(FitError::ConstantData { value: mean });
        }

        // Late-time mean: the last fifth of the sampled span (at least one sample).
        let t_late = t_last - 0.2 * span;
        let (sum, count) = t
            .iter()
            .zip(d)
            .filter(|(&tk, _)| tk >= t_late)
            .fold((0.0, 0usize), |(s, c), (_, &dk)| (s + dk, c + 1));
        let d_bar0 = sum / count as f64;
        if d_bar0.abs() <= 1e-12 * scale {
            return Err(FitError::ZeroSignal);
        }

        let t_abs_max = t_first.abs().max(t_last.abs());
        Ok(Self {
            t,
            d,
            ln_tl_min: (1e-3 * dt_min).ln(),
            ln_tl_max: (1e3 * t_abs_max.max(span)).ln(),
            dt_min,
            span,
            d_bar0,
            scale,
        })
    }

    /// The unit-amplitude shape 1 − exp(−t/t_L) cos(ωt) at every sample.
    fn shape(&self, t_l: f64, omega: f64) -> impl Iterator<Item = f64> + '_ {
        self.t
            .iter()
            .map(move |&t| 1.0 - (-t / t_l).exp() * (omega * t).cos())
    }

    /// D̄ eliminated exactly for given (t_L, ω): returns (D̄, SSR).
    fn project(&self, t_l: f64, omega: f64) -> (f64, f64) {
        let (mut gg, mut gd, mut dd) = (0.0, 0.0, 0.0);
        for (g, &dk) in self.shape(t_l, omega).zip(self.d) {
            gg += g * g;
            gd += g * dk;
            dd += dk * dk;
        }
        if gg <= f64::MIN_POSITIVE {
            return (0.0, dd);
        }
        let d_bar = gd / gg;
        (d_bar, (dd - gd * d_bar).max(0.0))
    }

    fn ssr(&self, p: &Params) -> f64 {
        let (d_bar, t_l, omega) = (p[0], p[1].exp(), p[2]);
        self.shape(t_l, omega)
            .zip(self.d)
            .map(|(g, &dk)| (d_bar * g - dk).powi(2))
            .sum()
    }

    /// Starting points: the best `count` grid points over (t_L, ω), with distinct ω, plus
    /// always the best one at ω = 0.
    fn starting_points(&self, count: usize) -> Vec<Params> {
        let t_l0 = self.loading_time_guess();
        let omega_nyquist = std::f64::consts::PI / self.dt_min;
        let omega_low = std::f64::consts::PI / (4.0 * self.span);

        let mut omegas = vec![0.0];
        if let Some(w) = self.zero_crossing_frequency() {
            omegas.extend([0.5 * w, 0.75 * w, w, 1.25 * w, 1.5 * w]);
        }
        let n_log = 48;
        let ratio = (omega_nyquist / omega_low).max(1.0);
        for i in 0..n_log {
            omegas.push(omega_low * ratio.powf(i as f64 / (n_log - 1) as f64));
        }

        let tl_lo = t_l0 / 30.0;
        let tl_hi = t_l0 * 30.0;
        let n_tl = 25;
        let tls: Vec<f64> = (0..n_tl)
            .map(|i| tl_lo * (tl_hi / tl_lo).powf(i as f64 / (n_tl - 1) as f64))
            .map(|x| x.clamp(self.ln_tl_min.exp(), self.ln_tl_max.exp()))
            .collect();

        // Best t_L for each ω.
        let mut per_omega: Vec<(f64, Params)> = omegas
            .iter()
            .map(|&w| {
                tls.iter()
                    .map(|&tl| {
                        let (db, s) = self.project(tl, w);
                        (s, Params::new(db, tl.ln(), w))
                    })
                    .min_by(|a, b| a.0.total_cmp(&b.0))
                    .expect("t_L grid is not empty")
            })
            .collect();
        let zero = per_omega[0];
        per_omega.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut starts: Vec<Params> = per_omega
            .iter()
            .take(count)
            .map(|&(_, p)| p)
            .filter(|p| p[0] != 0.0)
            .collect();
        if !starts.iter().any(|p| p[2] == 0.0) {
            starts.push(zero.1);
        }
        // The plain guess from the late-time mean and the (1 − 1/e) time.
        starts.push(Params::new(self.d_bar0, t_l0.ln(), 0.0));
        starts
    }

    /// Time at which D first reaches (1 − 1/e) D̄₀ (in the direction of D̄₀); span/3 if never.
    fn loading_time_guess(&self) -> f64 {
        let target = (1.0 - (-1.0_f64).exp()) * self.d_bar0;
        let mut order: Vec<usize> = (0..self.t.len()).collect();
        order.sort_by(|&a, &b| self.t[a].total_cmp(&self.t[b]));
        let reached = order
            .iter()
            .find(|&&k| self.d[k] * self.d_bar0.signum() >= target * self.d_bar0.signum())
            .map(|&k| self.t[k]);
        let guess = match reached {
            Some(t) if t > 0.0 => t,
            _ => self.span / 3.0,
        };
        guess.clamp(self.ln_tl_min.exp(), self.ln_tl_max.exp())
    }

    /// ω from the mean spacing of the zero crossings of D − D̄₀ (a half period each), if at
    /// least two crossings are seen.
    fn zero_crossing_frequency(&self) -> Option<f64> {
        let mut order: Vec<usize> = (0..self.t.len()).collect();
        order.sort_by(|&a, &b| self.t[a].total_cmp(&self.t[b]));
        let mut crossings = Vec::new();
        for w in order.windows(2) {
            let (a, b) = (self.d[w[0]] - self.d_bar0, self.d[w[1]] - self.d_bar0);
            if a == 0.0 || (a.signum() != b.signum() && b != 0.0) {
                // Linear interpolation of the crossing time.
                let (ta, tb) = (self.t[w[0]], self.t[w[1]]);
                let frac = if a == b { 0.0 } else { a / (a - b) };
                crossings.push(ta + frac * (tb - ta));
            }
        }
        if crossings.len() < 2 {
            return None;
        }
        let half_period =
            (crossings[crossings.len() - 1] - crossings[0]) / (crossings.len() - 1) as f64;
        (half_period > 0.0).then(|| std::f64::consts::PI / half_period)
    }

    /// Residuals and Jacobian in the iteration's parameters (D̄, ln t_L, ω), accumulated as
    /// JᵀJ and Jᵀr.
    fn normal_equations(&self, p: &Params) -> (Matrix3<f64>, Vector3<f64>, f64) {
        let (d_bar, t_l, omega) = (p[0], p[1].exp(), p[2]);
        let mut jtj = Matrix3::zeros();
        let mut jtr = Vector3::zeros();
        let mut ssr = 0.0;
        for (&t, &dk) in self.t.iter().zip(self.d) {
            let e = (-t / t_l).exp();
            let (s, c) = (omega * t).sin_cos();
            let r = d_bar * (1.0 - e * c) - dk;
            let j = Vector3::new(1.0 - e * c, -d_bar * e * c * t / t_l, d_bar * e * s * t);
            jtj += j * j.transpose();
            jtr += j * r;
            ssr += r * r;
        }
        (jtj, jtr, ssr)
    }

    fn clamp(&self, mut p: Params) -> (Params, bool) {
        let clamped = p[1] < self.ln_tl_min || p[1] > self.ln_tl_max;
        p[1] = p[1].clamp(self.ln_tl_min, self.ln_tl_max);
        (p, clamped)
    }

    fn levenberg_marquardt(&self, start: Params, options: &FitOptions) -> LmResult {
        let (mut p, _) = self.clamp(start);
        let (mut jtj, mut jtr, mut ssr) = self.normal_equations(&p);
        let mut lambda = 1e-3;
        let mut converged = false;
        let ssr_floor = (1e-30 * self.scale * self.scale) * self.t.len() as f64;
        for _ in 0..options.max_iterations {
            if ssr <= ssr_floor {
                converged = true;
                break;
            }
            let diag_floor = 1e-12 * jtj.diagonal().max().max(f64::MIN_POSITIVE);
            let mut accepted = false;
            while lambda < 1e16 {
                let mut a = jtj;
                for i in 0..3 {
                    a[(i, i)] += lambda * jtj[(i, i)].max(diag_floor);
                }
                let Some(step) = a.cholesky().map(|ch| ch.solve(&(-jtr))) else {
                    lambda *= 10.0;
                    continue;
                };
                let (trial, _) = self.clamp(p + step);
                let trial_ssr = self.ssr(&trial);
                if trial_ssr.is_finite() && trial_ssr <= ssr {
                    let small_step = (0..3)
                        .all(|i| (trial[i] - p[i]).abs() <= options.tolerance * (1.0 + p[i].abs()));
                    let small_gain = ssr - trial_ssr <= options.tolerance * ssr;
                    p = trial;
                    (jtj, jtr, ssr) = self.normal_equations(&p);
                    lambda = (lambda / 3.0).max(1e-15);
                    accepted = true;
                    if small_step || (small_gain && lambda < 1e-6) {
                        converged = true;
                    }
                    break;
                }
                lambda *= 4.0;
            }
            if !accepted {
                // No downhill step at any damping: a (numerically) stationary point.
                converged = true;
            }
            if converged {
                break;
            }
        }
        let at_bound = p[1] <= self.ln_tl_min || p[1] >= self.ln_tl_max;
        LmResult {
            p,
            ssr,
            converged: converged && !at_bound,
        }
    }

    /// Errors, |ω| and the residual of the winning run.
    fn finish(&self, run: LmResult) -> TransientFit {
        let n = self.t.len();
        let mut p = run.p;
        p[2] = p[2].abs();
        let (d_bar, t_l, omega) = (p[0], p[1].exp(), p[2]);
        let s2 = run.ssr / (n - 3) as f64;

        // Jacobian in the reported parameters (D̄, t_L, ω).
        let mut jtj = Matrix3::zeros();
        for &t in self.t {
            let e = (-t / t_l).exp();
            let (s, c) = (omega * t).sin_cos();
            let j = Vector3::new(
                1.0 - e * c,
                -d_bar * e * c * t / (t_l * t_l),
                d_bar * e * s * t,
            );
            jtj += j * j.transpose();
        }
        let errors = if s2 == 0.0 {
            Vector3::zeros()
        } else {
            self.covariance_errors(&jtj, s2)
                .unwrap_or_else(|| self.scan_errors(&p, run.ssr, s2))
        };
        TransientFit {
            d_bar,
            t_l,
            omega,
            d_bar_err: errors[0],
            t_l_err: errors[1],
            omega_err: errors[2],
            residual_rms: (run.ssr / n as f64).sqrt(),
            n_points: n,
            converged: run.converged,
        }
    }

    /// √diag(s² (JᵀJ)⁻¹), or None when JᵀJ is singular or too ill-conditioned (judged on the
    /// unit-diagonal scaled matrix).
    fn covariance_errors(&self, jtj: &Matrix3<f64>, s2: f64) -> Option<Vector3<f64>> {
        let diag = jtj.diagonal();
        // Inputs are finite, so the entries are too: a plain comparison suffices.
        if diag.iter().any(|&x| x <= 1e-300 || !x.is_finite()) {
            return None;
        }
        let scale = diag.map(|x| 1.0 / x.sqrt());
        let scaled = Matrix3::from_fn(|i, j| jtj[(i, j)] * scale[i] * scale[j]);
        let eig = scaled.symmetric_eigenvalues();
        let (lo, hi) = (eig.min(), eig.max());
        if lo <= 1e-12 * hi || !lo.is_finite() {
            return None;
        }
        let inv = scaled.cholesky()?.inverse();
        let errs = Vector3::from_fn(|i, _| (s2 * inv[(i, i)]).sqrt() * scale[i]);
        errs.iter().all(|e| e.is_finite()).then_some(errs)
    }

    /// Fallback errors: for each parameter alone, the half-width (smaller of the two sides)
    /// over which SSR rises by s², capped at the parameter's scan range.
    fn scan_errors(&self, p: &Params, ssr_min: f64, s2: f64) -> Vector3<f64> {
        let target = ssr_min + s2;
        let (d_bar, t_l, omega) = (p[0], p[1].exp(), p[2]);
        let ranges = [
            10.0 * self.scale.max(d_bar.abs()),
            self.ln_tl_max.exp(),
            std::f64::consts::PI / self.dt_min,
        ];
        let ssr_at = |i: usize, x: f64| -> f64 {
            let mut q = Params::new(d_bar, t_l, omega);
            q[i] = x;
            if q[1] <= 0.0 {
                return f64::INFINITY;
            }
            self.ssr(&Params::new(q[0], q[1].ln(), q[2]))
        };
        Vector3::from_fn(|i, _| {
            let centre = [d_bar, t_l, omega][i];
            let range = ranges[i];
            let mut best = range;
            for dir in [1.0, -1.0] {
                let beyond = |h: f64| ssr_at(i, centre + dir * h) >= target;
                if !beyond(range) {
                    continue;
                }
                let (mut lo, mut hi) = (0.0, range);
                for _ in 0..100 {
                    let mid = 0.5 * (lo + hi);
                    if beyond(mid) {
                        hi = mid;
                    } else {
                        lo = mid;
                    }
                }
                best = best.min(hi);
            }
            best
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// (D̄, t_L, ω): underdamped, moderately damped, strongly damped with ω = 0, and a slow
    /// many-period oscillation.
    const CASES: [(f64, f64, f64); 4] = [
        (0.2, 1.5, 0.8),
        (0.1, 0.8, 1.5),
        (0.15, 0.6, 0.0),
        (0.3, 4.0, 2.5),
    ];

    /// A good fit has no doubts; each failure the issue named gives its reason: a run shorter
    /// than its loading time, a capsule that starts deformed, absurd errors.
    #[test]
    fn fit_doubts_name_each_reason() {
        let t = times(200, 10.0);
        let d: Vec<f64> = t
            .iter()
            .map(|&x| transient_model(x, 0.1, 1.0, 0.8))
            .collect();
        let f = fit_transient(&t, &d).unwrap();
        assert!(doubts(&f, &t, &d).is_empty(), "{:?}", doubts(&f, &t, &d));
        // the same capsule cut at 0.5 t*: t_L = 1 is beyond the run
        let (ts, ds) = (&t[..11], &d[..11]);
        let g = fit_transient(ts, ds).unwrap();
        let why = doubts(&g, ts, ds);
        assert!(why.iter().any(|w| w.contains("exceeds the run")), "{why:?}");
        // a capsule that starts at D = 0.5 and relaxes
        let e: Vec<f64> = t.iter().map(|&x| 0.1 + 0.4 * (-x).exp()).collect();
        if let Ok(h) = fit_transient(&t, &e) {
            let why = doubts(&h, &t, &e);
            assert!(why.iter().any(|w| w.contains("start spherical")), "{why:?}");
        }
        // errors far beyond the values
        let mut bad = f;
        bad.t_l_err = 124.0;
        bad.omega_err = 1e11;
        let why = doubts(&bad, &t, &d);
        assert!(why.iter().any(|w| w.starts_with("t_L")), "{why:?}");
        assert!(why.iter().any(|w| w.starts_with("ω")), "{why:?}");
        bad.converged = false;
        bad.d_bar_err = f64::NAN;
        let why = doubts(&bad, &t, &d);
        assert!(why.iter().any(|w| w.contains("Levenberg")));
        assert!(why.iter().any(|w| w.contains("not finite")));
    }

    fn times(n: usize, t_end: f64) -> Vec<f64> {
        (0..n).map(|k| t_end * k as f64 / (n - 1) as f64).collect()
    }

    fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
        // Box–Muller.
        let u1: f64 = 1.0 - rng.random::<f64>();
        let u2: f64 = rng.random::<f64>();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    fn sample(t: &[f64], (d, tl, w): (f64, f64, f64), noise: f64, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        t.iter()
            .map(|&tk| transient_model(tk, d, tl, w) + noise * gaussian(&mut rng))
            .collect()
    }

    fn assert_finite(f: &TransientFit) {
        for x in [
            f.d_bar,
            f.t_l,
            f.omega,
            f.d_bar_err,
            f.t_l_err,
            f.omega_err,
            f.residual_rms,
        ] {
            assert!(x.is_finite(), "non-finite field in {f:?}");
        }
        assert!(f.omega >= 0.0 && f.t_l > 0.0, "{f:?}");
        assert!(f.d_bar_err >= 0.0 && f.t_l_err >= 0.0 && f.omega_err >= 0.0);
    }

    #[test]
    fn analysis_fit_is_exact_on_noiseless_data() {
        let t = times(201, 20.0);
        for case in CASES {
            let d = sample(&t, case, 0.0, 0);
            let f = fit_transient(&t, &d).unwrap();
            assert_finite(&f);
            assert!(f.converged, "{case:?}: {f:?}");
            assert_eq!(f.n_points, 201);
            assert!((f.d_bar - case.0).abs() < 1e-8, "{case:?}: {f:?}");
            assert!((f.t_l - case.1).abs() < 1e-8, "{case:?}: {f:?}");
            assert!((f.omega - case.2).abs() < 1e-8, "{case:?}: {f:?}");
            assert!(f.residual_rms < 1e-10, "{case:?}: {f:?}");
        }
    }

    #[test]
    fn analysis_fit_reports_nonnegative_omega_for_either_sign() {
        let t = times(101, 15.0);
        let d = sample(&t, (0.2, 2.0, -0.9), 0.0, 0);
        let f = fit_transient(&t, &d).unwrap();
        assert!((f.omega - 0.9).abs() < 1e-8, "{f:?}");
        // An LM run that ends at −ω (the iteration may cross zero) reports +ω, same errors.
        let d = sample(&t, (0.2, 2.0, 0.9), 0.003, 5);
        let problem = Problem::new(&t, &d).unwrap();
        let best = fit_transient(&t, &d).unwrap();
        let p = Params::new(best.d_bar, best.t_l.ln(), -best.omega);
        let ssr = problem.ssr(&p);
        let mirrored = problem.finish(LmResult {
            p,
            ssr,
            converged: true,
        });
        assert_eq!(mirrored.omega, best.omega);
        assert!((mirrored.omega_err - best.omega_err).abs() <= 1e-12 * best.omega_err);
    }

    #[test]
    fn analysis_fit_does_not_depend_on_sample_order() {
        let t = times(121, 12.0);
        let d = sample(&t, CASES[0], 0.004, 7);
        let a = fit_transient(&t, &d).unwrap();
        let (mut tr, mut dr) = (t.clone(), d.clone());
        tr.reverse();
        dr.reverse();
        let b = fit_transient(&tr, &dr).unwrap();
        assert!((a.d_bar - b.d_bar).abs() < 1e-9 && (a.t_l - b.t_l).abs() < 1e-7);
        assert!((a.omega - b.omega).abs() < 1e-7);
    }

    /// Over many noise realisations: the truth lies within 3σ of every fit; about 68 % within
    /// 1σ; the stated σ matches the scatter of the estimates; the residual matches the noise.
    #[test]
    fn analysis_fit_recovers_noisy_parameters_within_stated_errors() {
        let t = times(201, 20.0);
        let seeds = 40u64;
        let mut pooled = Vec::new();
        for (ci, case) in CASES.iter().enumerate() {
            let noise = 0.02 * case.0;
            let truth = [case.0, case.1, case.2];
            // ω is not identified to first order at ω = 0: test D̄ and t_L there.
            let tested = if case.2 == 0.0 { 2 } else { 3 };
            let mut within_1 = 0usize;
            let mut est = vec![Vec::new(); 3];
            let mut err = vec![Vec::new(); 3];
            for seed in 0..seeds {
                let d = sample(&t, *case, noise, 1000 * ci as u64 + seed);
                let f = fit_transient(&t, &d).unwrap();
                assert_finite(&f);
                assert!(f.converged, "{case:?} seed {seed}: {f:?}");
                let rms_ratio = f.residual_rms / noise;
                assert!((0.8..1.2).contains(&rms_ratio), "{case:?}: {f:?}");
                let p = [f.d_bar, f.t_l, f.omega];
                let e = [f.d_bar_err, f.t_l_err, f.omega_err];
                if case.2 == 0.0 {
                    // Not resolved: no oscillation within the loading time.
                    assert!(f.omega < 1.0 / case.1, "{case:?} seed {seed}: {f:?}");
                }
                for i in 0..tested {
                    let z = (p[i] - truth[i]).abs() / e[i];
                    assert!(z < 3.5, "{case:?} seed {seed} param {i}: {z:.2}σ, {f:?}");
                    within_1 += usize::from(z < 1.0);
                    est[i].push(p[i]);
                    err[i].push(e[i]);
                }
                // Errors in proportion to the noise, not to the signal: D̄ from ~n samples.
                let d_bar_ref = noise / (t.len() as f64).sqrt();
                assert!(
                    (0.5..5.0).contains(&(f.d_bar_err / d_bar_ref)),
                    "{case:?}: {f:?}"
                );
            }
            let frac = within_1 as f64 / (tested as f64 * seeds as f64);
            assert!((0.5..0.85).contains(&frac), "{case:?}: {frac} within 1σ");
            for i in 0..tested {
                let n = est[i].len() as f64;
                let mean = est[i].iter().sum::<f64>() / n;
                let scatter =
                    (est[i].iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
                let stated = err[i].iter().sum::<f64>() / n;
                let ratio = scatter / stated;
                pooled.push(ratio);
                assert!(
                    (0.65..1.5).contains(&ratio),
                    "{case:?} param {i}: scatter {scatter:e} vs stated {stated:e}"
                );
            }
        }
        // Pooled over the 11 (case, parameter) pairs the sampling noise of the ratio is ~4 %:
        // an error bar off by √2 either way fails here.
        let mean_ratio = pooled.iter().sum::<f64>() / pooled.len() as f64;
        assert!(
            (0.85..1.18).contains(&mean_ratio),
            "scatter/stated = {mean_ratio}"
        );
    }

    #[test]
    fn analysis_fit_errors_shrink_like_inverse_sqrt_n() {
        let case = CASES[0];
        let noise = 0.004;
        let mean_errors = |n: usize| -> [f64; 3] {
            let t = times(n, 20.0);
            let mut sum = [0.0; 3];
            for seed in 0..8 {
                let f = fit_transient(&t, &sample(&t, case, noise, 77 + seed)).unwrap();
                sum[0] += f.d_bar_err / 8.0;
                sum[1] += f.t_l_err / 8.0;
                sum[2] += f.omega_err / 8.0;
            }
            sum
        };
        let coarse = mean_errors(100);
        let fine = mean_errors(1600);
        for i in 0..3 {
            let ratio = coarse[i] / fine[i];
            assert!(
                (3.2..5.0).contains(&ratio),
                "param {i}: ratio {ratio} (expect 4)"
            );
        }
    }

    #[test]
    fn analysis_fit_rejects_degenerate_input() {
        let t = times(50, 10.0);
        assert_eq!(
            fit_transient(&t[..3], &[0.0, 0.1, 0.2]),
            Err(FitError::TooFewPoints { n: 3, min: 4 })
        );
        assert_eq!(
            fit_transient(&t, &t[..49]),
            Err(FitError::LengthMismatch {
                times: 50,
                values: 49
            })
        );
        let mut d = sample(&t, CASES[0], 0.0, 0);
        d[5] = f64::NAN;
        assert!(matches!(
            fit_transient(&t, &d),
            Err(FitError::NonFinite { index: 5, .. })
        ));
        assert!(matches!(
            fit_transient(&t, &[0.2; 50]),
            Err(FitError::ConstantData { .. })
        ));
        assert!(matches!(
            fit_transient(&t, &[0.0; 50]),
            Err(FitError::ConstantData { .. })
        ));
        assert_eq!(
            fit_transient(&[1.0, 1.0, 2.0, 2.0, 3.0], &[0.0, 0.1, 0.2, 0.2, 0.3]),
            Err(FitError::TooFewDistinctTimes { n: 3, min: 4 })
        );
        // Late-time mean zero: t = 0..9, last fifth t ≥ 7.2 holds D = 1, −1.
        let t10: Vec<f64> = (0..10).map(f64::from).collect();
        let alt: Vec<f64> = (0..10)
            .map(|k| if k % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        assert_eq!(fit_transient(&t10, &alt), Err(FitError::ZeroSignal));
    }

    /// Data the model does not describe still give a finite answer or an error, never a panic
    /// or NaN: a step, pure noise about a mean, an undamped oscillation, a linear ramp.
    #[test]
    fn analysis_fit_is_finite_on_awkward_data() {
        let t = times(80, 8.0);
        let step: Vec<f64> = t.iter().map(|&x| if x > 0.0 { 0.2 } else { 0.0 }).collect();
        let undamped: Vec<f64> = t.iter().map(|&x| 0.1 * (1.0 - (1.3 * x).cos())).collect();
        let ramp: Vec<f64> = t.iter().map(|&x| 0.01 * x).collect();
        let mut inputs = vec![step, undamped, ramp];
        for seed in 0..20 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            inputs.push((0..80).map(|_| 0.1 + 0.05 * gaussian(&mut rng)).collect());
        }
        for d in inputs {
            if let Ok(f) = fit_transient(&t, &d) {
                assert_finite(&f);
            }
        }
        // Four points: the minimum, with one degree of freedom.
        let t4 = [0.0, 1.0, 2.0, 3.0];
        let d4: Vec<f64> = t4
            .iter()
            .map(|&x| transient_model(x, 0.2, 0.7, 0.4) + 1e-3 * x)
            .collect();
        let f = fit_transient(&t4, &d4).unwrap();
        assert_finite(&f);
    }
}
