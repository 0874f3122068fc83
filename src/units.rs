//! Dimensionless inputs → lattice values, in ONE place (docs/design.md §1).
//!
//! Lattice units: Δx = Δt = 1, ρ0 = 1, c_s² = 1/3. ν = (τ − ½)/3, μ = ρ0 ν. Walls at
//! z = −½ and z = Nz − ½, gap H = Nz, wall speeds ±U_w with U_w = γ̇H/2 (top wall +x).
//! Capsules: k_S = μγ̇R/Ca (Krüger's Skalak modulus, = 3 G_s of Barthès-Biesel), k_α = C k_S,
//! μ_m = Bq μ R, κ = (κ/k_S R²) k_S R², E_M = (E_M/k_S) k_S, k_V = (k_V R/k_S) k_S/R; capillary time t* = Rμ/k_S = Ca/γ̇.

use crate::config::Config;
use serde::Serialize;

/// Stability cap of the Maxwell spring, E_M ≤ 0.15 μ (lattice units). The explicit IB-LB
/// coupling sees the spring's stiffness at every step; in the convergence study (issue notes:
/// R = 5, Ca = 0.2, 16 t*) E_M = 0.17 μ ran at Bq = 10 and 50, 0.33 μ ran at Bq = 50 but blew
/// up at Bq = 10 after 15 t*, and ≥ 0.42 μ blew up at Bq = 50.
pub const MAXWELL_STABILITY_CAP: f64 = 0.15;

/// The cap when capsules can touch (more than one capsule), E_M ≤ 0.03 μ. In a dense
/// suspension the membranes develop a node-scale, mostly in-plane oscillation that the kernel
/// barely damps when the mesh is finer than the lattice (edge 0.75 Δx at R = 5 with 1280
/// faces). Measured on the quick setup (R = 5, Re = 0.05, τ = 1, fcc): φ = 0.3, Ca = 0.8,
/// Bq = 10 blew up at the first collisions (strain ≈ 1) with E_M = 0.15 μ and survived
/// 2.5 t* with 0.0375 μ. φ = 0.4, Ca = 1, Bq = 50 with the two-point kernel: 0.15 μ blew up
/// at 0.85 t* (the node-scale part of the node velocities grew 3.4× every 120 steps from
/// step 1200 on), 0.03 μ ran 3 t*; with the 3-point kernel and k_V = 500 k_S/R: 0.15 μ blew up
/// at 4.4 t*, 0.075 μ at 8.3 t*, 0.03 μ ran 10 t* (volume error ≤ 0.26 %). An elastic
/// membrane of the same stiffness (k_S = 0.15 μ, Bq = 0) blows up the same way, so it is not
/// the Maxwell branch as such; bending resistance does not help (the mode is in-plane).
pub const MAXWELL_CONTACT_CAP: f64 = 0.03;

/// The cap with the semi-implicit node move (`ibm.viscous_move = "self_mobility"`), for one
/// capsule or many, E_M ≤ 2 μ: the move takes the spring's stiff part implicitly, so the
/// explicit bound above no longer applies. Measured (docs/validation.md): the quick capsule
/// (R = 5, Re = 0.05, Ca = 0.2, Bq = 50, scale 16) ran 20 t* at E_M = 2.4 μ and blew up at
/// 36.6 t* at 4.8 μ; at the paper's settings (R = 8, Re = 0.01) t_M γ̇ = 0.05 at Bq = 50 needs
/// 0.2 μ, and a perturbed capsule at rest stayed smooth for 24 000 steps at 1.2 μ.
pub const MAXWELL_SELF_MOBILITY_CAP: f64 = 2.0;

/// Target t_M γ̇ of the automatic Maxwell modulus: the branch acts as the dashpot μ_m when its
/// relaxation is fast against the membrane's deformation cycle 1/γ̇ (study: D changes by
/// 0.1 % from t_M γ̇ = 0.2 to 0.1).
pub const MAXWELL_TARGET_TM_SHEAR: f64 = 0.05;

/// E_M/k_S chosen when `capsule.maxwell_modulus` is omitted: the stiffest spring within the
/// stability cap (`cap` μ: [`MAXWELL_STABILITY_CAP`] for one capsule, [`MAXWELL_CONTACT_CAP`]
/// for several), and no stiffer than needed for t_M γ̇ = 0.05: E_M = min(μ_m γ̇ / 0.05, cap μ).
/// With it the Maxwell branch is converged whenever the cap allows (t_M γ̇ ≤ 0.1 is reported as
/// converged; above, the run warns).
pub fn auto_maxwell_modulus(mu: f64, mu_m: f64, shear_rate: f64, k_s: f64, cap: f64) -> f64 {
    let e = (mu_m * shear_rate / MAXWELL_TARGET_TM_SHEAR).min(cap * mu);
    if e > 0.0 && k_s > 0.0 {
        e / k_s
    } else {
        1.0
    }
}

/// Most steps a run (or one of its output intervals) may take: beyond it a step count does
/// not fit the outputs' integers, and no run of this code would end.
pub const MAX_STEPS: f64 = 1e15;

/// An error naming the `[run]` key whose step count is beyond [`MAX_STEPS`] (for example a
/// `run.duration` of 10³⁰ t*), or `Ok`.
pub fn check_step_counts(c: &Config, d: &Derived) -> Result<(), String> {
    let per = match (&d.capsule, c.run.duration.is_some()) {
        (Some(cd), true) => cd.t_star,
        _ => 1.0,
    };
    let unit = if c.run.duration.is_some() {
        " t*"
    } else {
        " steps"
    };
    let keys = [
        ("run.duration", c.run.duration.unwrap_or(0.0)),
        ("run.steps", c.run.steps.map_or(0.0, |s| s as f64 / per)),
        ("run.output_every", c.run.output_every),
        ("run.vtk_every", c.run.vtk_every),
        ("run.checkpoint_every", c.run.checkpoint_every),
    ];
    for (key, v) in keys {
        let steps = v * per;
        if steps.is_nan() || steps > MAX_STEPS {
            return Err(format!(
                "{key} = {v}{unit} is {steps:.3e} steps; at most {MAX_STEPS:.0e} steps are allowed"
            ));
        }
    }
    Ok(())
}

/// Every derived lattice value of a run.
#[derive(Debug, Clone, Serialize)]
pub struct Derived {
    /// Kinematic viscosity ν = (τ − ½)/3.
    pub viscosity: f64,
    /// Dynamic viscosity μ = ρ0 ν.
    pub dynamic_viscosity: f64,
    /// Shear rate γ̇ (1/step).
    pub shear_rate: f64,
    /// Wall gap H = Nz.
    pub wall_gap: f64,
    /// Wall speed U_w = γ̇H/2 (top wall +x, bottom −x).
    pub wall_speed: f64,
    /// U_w √3, the wall Mach number.
    pub wall_mach: f64,
    /// Reynolds number γ̇R²/ν (0 without capsules).
    pub reynolds: f64,
    pub capsule: Option<CapsuleDerived>,
    /// Number of steps of the run.
    pub steps: u64,
    /// Output interval in steps.
    pub output_every_steps: u64,
    /// VTK interval in steps (0 = none).
    pub vtk_every_steps: u64,
    /// Checkpoint interval in steps (0 = none on schedule).
    pub checkpoint_every_steps: u64,
    /// Seconds between batch progress lines.
    pub progress_every_s: f64,
}

/// Derived membrane values.
#[derive(Debug, Clone, Serialize)]
pub struct CapsuleDerived {
    pub radius: f64,
    /// Shear modulus k_S = μγ̇R/Ca.
    pub k_s: f64,
    /// Area-dilation modulus k_α = C k_S.
    pub k_alpha: f64,
    /// Membrane viscosity μ_m = Bq μ R.
    pub mu_m: f64,
    /// Maxwell spring E_M (and E_M/k_S) and relaxation time t_M = μ_m/E_M (steps).
    pub e_m: f64,
    pub maxwell_modulus: f64,
    /// The stability cap of E_M/μ that applies ([`MAXWELL_SELF_MOBILITY_CAP`] with the
    /// semi-implicit move, else [`MAXWELL_STABILITY_CAP`] for one capsule and
    /// [`MAXWELL_CONTACT_CAP`] for several).
    pub maxwell_cap: f64,
    /// The self-mobility scale of the semi-implicit move, or `None` with the explicit move.
    pub self_mobility_scale: Option<f64>,
    /// Whether the semi-implicit move reads the two-step mean of the interpolated velocity
    /// (`ibm.two_step_mean`; false with the explicit move).
    pub two_step_mean: bool,
    pub t_m: f64,
    /// t_M γ̇: the Maxwell branch is a converged dashpot for t_M γ̇ ≲ 0.1.
    pub t_m_shear: f64,
    /// Volume modulus k_V.
    pub k_v: f64,
    /// Helfrich bending modulus κ = bending · k_S R².
    pub kappa: f64,
    /// Capillary time t* = Rμ/k_S in steps.
    pub t_star: f64,
}

impl Derived {
    pub fn from_config(c: &Config) -> Self {
        let nu = (c.domain.tau - 0.5) / 3.0;
        let mu = nu;
        let g = c.shear_rate();
        let h = c.domain.size[2] as f64;
        let uw = c.wall_speed();
        let capsule = c.capsule.as_ref().map(|cap| {
            let k_s = if g > 0.0 {
                mu * g * cap.radius / cap.capillary
            } else {
                0.0
            };
            let mu_m = cap.boussinesq * mu * cap.radius;
            let many = c.suspension.is_some() || cap.centres.len() > 1;
            let implicit = c.ibm.viscous_move == crate::config::ViscousMoveKind::SelfMobility;
            let maxwell_cap = if implicit {
                MAXWELL_SELF_MOBILITY_CAP
            } else if many {
                MAXWELL_CONTACT_CAP
            } else {
                MAXWELL_STABILITY_CAP
            };
            let ratio = cap
                .maxwell_modulus
                .unwrap_or_else(|| auto_maxwell_modulus(mu, mu_m, g, k_s, maxwell_cap));
            let e_m = ratio * k_s;
            CapsuleDerived {
                radius: cap.radius,
                k_s,
                k_alpha: cap.area_ratio * k_s,
                mu_m,
                e_m,
                maxwell_modulus: ratio,
                maxwell_cap,
                self_mobility_scale: implicit.then_some(c.ibm.self_mobility_scale),
                two_step_mean: implicit && c.ibm.two_step_mean,
                t_m: if e_m > 0.0 { mu_m / e_m } else { 0.0 },
                t_m_shear: if e_m > 0.0 { mu_m / e_m * g } else { 0.0 },
                k_v: cap.volume_modulus * k_s / cap.radius,
                kappa: cap.bending * k_s * cap.radius * cap.radius,
                t_star: if k_s > 0.0 {
                    cap.radius * mu / k_s
                } else {
                    0.0
                },
            }
        });
        let reynolds = c
            .capsule
            .as_ref()
            .map_or(0.0, |cap| g * cap.radius * cap.radius / nu);
        let t_star = capsule.as_ref().map_or(0.0, |cd| cd.t_star);
        let to_steps = |v: f64| -> u64 {
            if c.run.duration.is_some() {
                (v * t_star).round() as u64
            } else {
                v.round() as u64
            }
        };
        let steps = match (c.run.steps, c.run.duration) {
            (Some(s), _) => s,
            (None, Some(d)) => to_steps(d).max(1),
            _ => 0,
        };
        Derived {
            viscosity: nu,
            dynamic_viscosity: mu,
            shear_rate: g,
            wall_gap: h,
            wall_speed: uw,
            wall_mach: uw * 3f64.sqrt(),
            reynolds,
            capsule,
            steps,
            output_every_steps: to_steps(c.run.output_every).max(1),
            vtk_every_steps: to_steps(c.run.vtk_every),
            checkpoint_every_steps: if c.run.checkpoint_every > 0.0 {
                to_steps(c.run.checkpoint_every).max(1)
            } else {
                0
            },
            progress_every_s: c.run.progress_every_s,
        }
    }

    /// Time in user units: t/t* with capsules, else the step.
    pub fn time_of(&self, step: u64) -> f64 {
        match &self.capsule {
            Some(cd) if cd.t_star > 0.0 => step as f64 / cd.t_star,
            _ => step as f64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_values() {
        // The paper's setup: 128³, R = 8, Re = 0.01, τ = 1, Ca = 0.2, Bq = 50.
        let text = "[domain]\nsize=[128,128,128]\n[flow]\nreynolds=0.01\n[run]\nduration=10.0\noutput_every=0.1\n\
                    [capsule]\nradius=8.0\ncapillary=0.2\nboussinesq=50.0\n";
        let l = crate::config::parse(text, "t", &[]).unwrap();
        let d = Derived::from_config(&l.config);
        let nu = 1.0 / 6.0;
        assert!((d.shear_rate - 0.01 * nu / 64.0).abs() < 1e-18);
        assert!((d.wall_speed - d.shear_rate * 64.0).abs() < 1e-18);
        let cd = d.capsule.unwrap();
        assert!((cd.k_s - nu * d.shear_rate * 8.0 / 0.2).abs() < 1e-18);
        assert!((cd.mu_m - 50.0 * nu * 8.0).abs() < 1e-12);
        // t* = Ca/γ̇.
        assert!((cd.t_star - 0.2 / d.shear_rate).abs() < 1e-6 * cd.t_star);
        assert_eq!(d.steps, (10.0 * cd.t_star).round() as u64);
        assert!((d.reynolds - 0.01).abs() < 1e-15);
    }

    /// The automatic spring: at the paper's settings (Bq = 50, Ca = 0.2) t_M γ̇ = 0.05 needs
    /// E_M ≈ 0.21 μ. The explicit move caps it at 0.15 μ for one capsule and 0.03 μ for a
    /// suspension (a jump between the φ panels); the self-mobility move, the default, gives
    /// 0.05 to both.
    #[test]
    fn automatic_spring_is_one_rule_with_the_default_move() {
        let base = "[domain]\nsize=[64,64,64]\n[flow]\nreynolds=0.01\n[run]\nduration=1.0\noutput_every=0.1\n\
                    [capsule]\nradius=8.0\ncapillary=0.2\nboussinesq=50.0\n";
        let tm = |extra: &str| {
            let l = crate::config::parse(&format!("{base}{extra}"), "t", &[]).unwrap();
            let cd = Derived::from_config(&l.config).capsule.unwrap();
            (cd.t_m_shear, cd.e_m * 6.0)
        };
        let ex = "[ibm]\nviscous_move=\"explicit\"\n";
        let susp = "[suspension]\ncount=10\npacking=\"random\"\n";
        let (one_ex, e_one) = tm(ex);
        let (many_ex, _) = tm(&format!("{ex}{susp}"));
        let (one_sm, e_sm) = tm("");
        let (many_sm, _) = tm(susp);
        assert!((e_one - MAXWELL_STABILITY_CAP).abs() < 1e-12, "{e_one}");
        assert!(
            one_ex > 0.06 && many_ex > 5.0 * one_ex,
            "{one_ex} {many_ex}"
        );
        assert!((one_sm - MAXWELL_TARGET_TM_SHEAR).abs() < 1e-12, "{one_sm}");
        assert!((many_sm - one_sm).abs() < 1e-12, "{many_sm}");
        assert!(e_sm > 0.2 && e_sm < 0.22, "E_M/μ = {e_sm}");
    }
}
