//! The plan a run prints before it steps, and the warnings for inputs outside the ranges where
//! the method is known to work (`run --strict` refuses them instead). The ranges are those of
//! the validations in docs/validation.md and README's Validation section: BGK at τ near ½
//! loses accuracy and needs ~1/(τ − ½) steps per viscous time; the IB membrane is resolved when
//! its edges are about the lattice spacing (0.5–1 Δx in every validated case); the membrane's
//! elastic time t* must span many steps for the explicit force to be a smooth load.

use crate::units::Derived;

/// Ranges outside which a run is warned about.
pub const TAU_MIN: f64 = 0.51;
/// Largest τ of the validations' kind (BGK's error grows with τ at walls).
pub const TAU_MAX: f64 = 3.0;
/// Fewest steps per capillary time t*.
pub const T_STAR_MIN_STEPS: f64 = 20.0;
/// Most steps of one run before it is called hopeless on one machine.
pub const MAX_PLANNED_STEPS: u64 = 100_000_000;
/// Range of the mean mesh edge in Δx.
pub const EDGE_RANGE: [f64; 2] = [0.3, 2.0];
/// Shortest mean edge (Δx) for a viscous membrane (Bq > 0) without a warning, with the explicit
/// move, or the semi-implicit one without the two-step mean and at a self-mobility scale below
/// [`DAMPING_SCALE`]. Finer meshes then carry a face-to-face mode of the viscous tension (the
/// lagged drag feeding the lattice's mode that flips every step, docs/validation.md §7); at
/// Bq = 50 it crumples the membrane once the turning shape is compressed. Quick capsule (R = 5,
/// two-point kernel, automatic spring), self-mobility scale 16 without the mean: edge 0.75 Δx
/// stopped at 51.8 t* (Ca = 0.2) and 9.2 t* (Ca = 1), edge 1.0 Δx ran 70 t* (volume error
/// < 4·10⁻⁴) and 18–20 t* (docs/validation.md §4).
pub const VISCOUS_EDGE_MIN: f64 = 0.9;
/// The self-mobility scale from which the face mode is damped on the finer meshes without the
/// two-step mean: scale 64 held the 0.75 Δx mesh at Ca = 1, Bq = 50 for 20 t*.
pub const DAMPING_SCALE: f64 = 64.0;
/// Shortest mean edge (Δx) for a viscous membrane without a warning with the two-step mean
/// (the default) or at a scale of at least [`DAMPING_SCALE`]: the finest mesh measured to hold
/// (0.75 Δx, the quick capsule and the dense box; 0.55 Δx failed at scale 16 without the
/// mean and has not been measured with it).
pub const VISCOUS_EDGE_MIN_DAMPED: f64 = 0.7;

/// What the run will do and what is suspicious about it.
#[derive(Debug, Clone, Default)]
pub struct Plan {
    pub lines: Vec<String>,
    pub warnings: Vec<String>,
}

/// The plan of a run with derived values `d`, BGK relaxation time `tau` and, with capsules,
/// the mean edge of the membrane mesh in Δx.
pub fn plan(d: &Derived, tau: f64, mean_edge: Option<f64>) -> Plan {
    let mut p = Plan::default();
    let mut line = format!("plan: {} steps", d.steps);
    if let Some(cd) = &d.capsule {
        line += &format!(
            ", t* = {:.1} steps, k_S = {:.3e}, γ̇ = {:.3e}",
            cd.t_star, cd.k_s, d.shear_rate
        );
        if cd.mu_m > 0.0 {
            line += &format!(
                ", μ_m = {:.3e}, E_M = {:.3e} ({:.3} μ), t_M·γ̇ = {:.3}",
                cd.mu_m,
                cd.e_m,
                cd.e_m / d.dynamic_viscosity,
                cd.t_m_shear
            );
        }
        if cd.t_star < T_STAR_MIN_STEPS {
            p.warnings.push(format!(
                "t* = {:.2} steps: the capillary time spans fewer than {T_STAR_MIN_STEPS} steps \
                 (raise R, or lower Re: t* = Ca/γ̇)",
                cd.t_star
            ));
        }
    }
    if let Some(e) = mean_edge {
        line += &format!(", mean edge {e:.2} Δx");
        if !(EDGE_RANGE[0]..=EDGE_RANGE[1]).contains(&e) {
            p.warnings.push(format!(
                "the mesh's mean edge is {e:.3} Δx, outside {:.1}–{:.1} Δx where the IB \
                 membrane is resolved (choose the mesh for the radius: icosphere n ≈ 1.6 R)",
                EDGE_RANGE[0], EDGE_RANGE[1]
            ));
        }
        let viscous = d.capsule.as_ref().filter(|cd| cd.mu_m > 0.0);
        let damped = viscous.is_some_and(|cd| {
            cd.two_step_mean || cd.self_mobility_scale.is_some_and(|s| s >= DAMPING_SCALE)
        });
        let min = if damped {
            VISCOUS_EDGE_MIN_DAMPED
        } else {
            VISCOUS_EDGE_MIN
        };
        if viscous.is_some() && e < min {
            p.warnings.push(format!(
                "membrane viscosity on a mesh of mean edge {e:.2} Δx (below {min} Δx): \
                 the viscous tension develops a face-to-face mode the kernel does not see, which \
                 at large Bq crumples the membrane after about one turn of the shape (γ̇t ≈ 8–10; \
                 docs/validation.md §4, §7); a coarser mesh (capsule.mesh ≈ 1.2 R) holds longer, \
                 and ibm.viscous_move = \"self_mobility\" with ibm.two_step_mean = true (the \
                 defaults) removes its cause down to {VISCOUS_EDGE_MIN_DAMPED} Δx, as a \
                 self-mobility scale ≥ {DAMPING_SCALE} without the mean holds it for one capsule"
            ));
        }
    }
    p.lines.push(line);
    if !(TAU_MIN..=TAU_MAX).contains(&tau) {
        p.warnings.push(format!(
            "τ = {tau}: outside {TAU_MIN}–{TAU_MAX}, where BGK with half-way walls is accurate \
             and stable (ν = {:.3e})",
            (tau - 0.5) / 3.0
        ));
    }
    if d.steps > MAX_PLANNED_STEPS {
        p.warnings.push(format!(
            "{} steps: more than {MAX_PLANNED_STEPS:.0e}, months on one machine",
            d.steps
        ));
    }
    p
}

/// Mean edge length of a triangle mesh (each edge once per face that has it).
pub fn mean_edge(vertices: &[[f64; 3]], faces: &[[u32; 3]]) -> f64 {
    let mut sum = 0.0;
    for f in faces {
        for k in 0..3 {
            let (a, b) = (vertices[f[k] as usize], vertices[f[(k + 1) % 3] as usize]);
            sum += ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
        }
    }
    sum / (3 * faces.len().max(1)) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The quick capsule has no warnings; a τ near ½, a huge run, a sub-step t* and a mesh far
    /// from the lattice spacing each give theirs.
    #[test]
    fn plan_warns_outside_the_known_ranges() {
        let text = |extra: &str| {
            format!(
                "[domain]\nsize=[32,32,32]\ntau={}\n[flow]\nreynolds=0.05\n[run]\nduration=1.0\n\
                 output_every=0.1\n[capsule]\nradius=5.0\ncapillary={}\n",
                if extra == "tau" { "0.500001" } else { "1.0" },
                match extra {
                    "soft" => "1e6",
                    "stiff" => "1e-6",
                    _ => "0.2",
                }
            )
        };
        let d = |extra: &str| {
            let l = crate::config::parse(&text(extra), "t", &[]).unwrap();
            (Derived::from_config(&l.config), l.config.domain.tau)
        };
        let (ok, tau) = d("");
        assert!(plan(&ok, tau, Some(0.75)).warnings.is_empty());
        // With membrane viscosity and the default move the 0.75 Δx mesh is not warned about, a
        // finer one is; with the explicit move or a weak damping the 0.75 Δx mesh is too, a
        // coarser one not.
        let viscous = |extra: &[&str]| {
            let mut set = vec!["capsule.boussinesq=50".to_string()];
            set.extend(extra.iter().map(|s| s.to_string()));
            Derived::from_config(&crate::config::parse(&text(""), "t", &set).unwrap().config)
        };
        let warned = |d: &Derived, e: f64| {
            plan(d, tau, Some(e))
                .warnings
                .iter()
                .any(|w| w.starts_with("membrane viscosity on a mesh"))
        };
        let v = viscous(&[]);
        assert!(!warned(&v, 0.75) && warned(&v, 0.6));
        for weak in [
            viscous(&["ibm.viscous_move=\"explicit\""]),
            viscous(&["ibm.self_mobility_scale=16", "ibm.two_step_mean=false"]),
        ] {
            assert!(warned(&weak, 0.75));
            assert!(plan(&weak, tau, Some(1.0)).warnings.is_empty());
        }
        let (t, tau) = d("tau");
        assert!(plan(&t, tau, Some(0.75))
            .warnings
            .iter()
            .any(|w| w.starts_with("τ")));
        let (s, tau) = d("soft");
        assert!(plan(&s, tau, Some(0.75))
            .warnings
            .iter()
            .any(|w| w.contains("months")));
        let (f, tau) = d("stiff");
        assert!(plan(&f, tau, Some(0.75))
            .warnings
            .iter()
            .any(|w| w.starts_with("t* =")));
        for e in [0.05, 4.0] {
            assert!(plan(&ok, 1.0, Some(e))
                .warnings
                .iter()
                .any(|w| w.contains("edge")));
        }
        let cube = [[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 4.0, 0.0]];
        assert!((mean_edge(&cube, &[[0, 1, 2]]) - 4.0).abs() < 1e-12);
    }
}
