//! What a finished run reports (docs/design.md §5 and §7), read back from its own files so that
//! `capsflow fit` and `plot` need nothing of the run itself: `summary.json` (inputs, the steady
//! values of D, θ and the radii, the suspension's stresses and viscosities) and the transient
//! fit of D(t) (`fit.csv`, merged into `summary.json`, drawn as `fit.png`/`fit.svg`).

use crate::analysis::{
    self, capsule_average, read_capsules_csv, steady_average, steady_value, Average, STEADY_BLOCKS,
    STEADY_FRACTION,
};
use crate::config::Loaded;
use crate::io::csv::{CsvWriter, Table};
use crate::units::Derived;
use anyhow::{Context, Result};
use serde_json::json;
use std::path::Path;

/// Writes `summary.json`: inputs and the steady values (mean over the last fifth) of D, θ and
/// the radii, averaged over capsules with err = std/√N; for one capsule err is the error of
/// its time mean from block averages (null with too few samples); `steady_err` says which.
pub fn write_summary(
    l: &Loaded,
    d: &Derived,
    dir: &Path,
    n: usize,
    v0: f64,
    wall: f64,
) -> Result<()> {
    let c = &l.config;
    let cap = c.capsule.as_ref().context("no [capsule]")?;
    let series = read_capsules_csv(&dir.join("capsules.csv"))?;
    let [nx, ny, nz] = c.domain.size;
    let mut out = json!({
        "inputs": {
            "Ca": cap.capillary, "Bq": cap.boussinesq, "phi": n as f64 * 4.0 / 3.0 * std::f64::consts::PI * cap.radius.powi(3) / (nx * ny * nz) as f64,
            "phi_mesh": n as f64 * v0 / (nx * ny * nz) as f64,
            "Re": d.reynolds, "N": n, "size": c.domain.size, "R": cap.radius, "tau": c.domain.tau,
            "law": cap.law, "area_ratio": cap.area_ratio, "maxwell_modulus": d.capsule.as_ref().map(|cd| cd.maxwell_modulus),
            "volume_modulus": cap.volume_modulus, "kernel": c.ibm.kernel,
        },
        "steps": d.steps,
        "t_star_steps": d.capsule.as_ref().map(|cd| cd.t_star),
        "wall_clock_s": wall,
        "provenance": crate::provenance::current(),
    });
    let mut window = 0;
    for (key, col) in [
        ("D", "D"),
        ("theta", "theta"),
        ("r1", "r1"),
        ("r2", "r2"),
        ("r3", "r3"),
    ] {
        let k = series
            .header
            .iter()
            .position(|h| h == col)
            .context("missing column")?;
        out[key] = if series.times.len() == 1 {
            // one capsule: the error of the time mean, from block averages over the window
            let a = steady_average(&series.times[0], &series.columns[0][k], STEADY_FRACTION)?;
            window = a.n;
            if a.n < STEADY_BLOCKS {
                json!({"mean": a.mean, "err": null})
            } else {
                serde_json::to_value(a)?
            }
        } else {
            let steady: Result<Vec<f64>, _> = (0..series.times.len())
                .map(|cidx| steady_value(&series.times[cidx], &series.columns[cidx][k]))
                .collect();
            let avg: Average = capsule_average(&steady?)?;
            serde_json::to_value(avg)?
        };
    }
    out["steady_err"] = json!(if series.times.len() > 1 {
        "std/√N over the capsules of their steady values".to_string()
    } else if window >= STEADY_BLOCKS {
        format!("one capsule: std/√{STEADY_BLOCKS} of block means over the last fifth")
    } else {
        "one capsule with too few samples in the last fifth for an error (null)".to_string()
    });
    let stress = steady_summary(dir, cap.capillary)?;
    if let (Some(o), Some(st)) = (out.as_object_mut(), stress.as_object()) {
        o.extend(st.clone());
    }
    std::fs::write(
        dir.join("summary.json"),
        serde_json::to_string_pretty(&out)?,
    )?;
    Ok(())
}

/// `capsflow fit DIR`: the damped-oscillator fit of D(t/t*) per capsule and of the capsule
/// average, written to `fit.csv`, merged into `summary.json`, plotted as `fit.png`/`fit.svg`.
/// Returns the JSON object of the fit.
///
/// `converged` in all three means a fit to trust: Levenberg–Marquardt met its tolerance and
/// [`analysis::doubts`] found nothing (sane errors, t_L within the run, a spherical start);
/// otherwise `fit_doubts` lists why. A fit that cannot be made at all (a run too short for
/// three parameters) is not an error of the run: `summary.json` then has `converged: false`,
/// the fitted values null and the reason in `fit_error`, and `fit.png` shows the data alone.
///
/// `per_capsule` holds the capsule average (mean ± std/√n) of the per-capsule fits that
/// converged, with `N` capsules and `converged` = n of them averaged; its values are null when
/// none converged. An unconverged fit stays in `fit.csv` (its `converged` is 0) and out of
/// the average.
pub fn fit_run(dir: &Path, quiet: bool) -> Result<serde_json::Value> {
    fit_run_until(dir, None, quiet)
}

/// [`fit_run`] of the samples with t/t* ≤ `until` only (`capsflow fit DIR --until T`): the
/// fit-window check of a run, the same fit with less of the run. Such a fit is returned and
/// printed but written nowhere, so the run's own `fit.csv`, `summary.json` and plot stay.
/// `until = None` is [`fit_run`].
pub fn fit_run_until(dir: &Path, until: Option<f64>, quiet: bool) -> Result<serde_json::Value> {
    let mut series = read_capsules_csv(&dir.join("capsules.csv"))?;
    if let Some(u) = until {
        anyhow::ensure!(
            u.is_finite() && u > 0.0,
            "--until must be a positive time in t*, got {u}"
        );
        series.truncate_at(u);
    }
    let k = series
        .header
        .iter()
        .position(|h| h == "D")
        .context("capsules.csv has no D column")?;
    let mut rows = Vec::new();
    let columns = [
        "capsule",
        "D_bar",
        "D_bar_err",
        "t_L",
        "t_L_err",
        "omega",
        "omega_err",
        "residual_rms",
        "converged",
    ];
    // one fit: its values (NaN where none could be made), whether to trust it, and why not
    let assess = |times: &[f64], values: &[f64]| match analysis::fit_transient(times, values) {
        Ok(f) => {
            let why = analysis::doubts(&f, times, values);
            (Some(f), why.is_empty(), why, None)
        }
        Err(e) => (None, false, Vec::new(), Some(e.to_string())),
    };
    let row = |c: f64, f: &Option<analysis::TransientFit>, ok: bool| -> [f64; 9] {
        let v = |g: fn(&analysis::TransientFit) -> f64| f.as_ref().map_or(f64::NAN, g);
        [
            c,
            v(|f| f.d_bar),
            v(|f| f.d_bar_err),
            v(|f| f.t_l),
            v(|f| f.t_l_err),
            v(|f| f.omega),
            v(|f| f.omega_err),
            v(|f| f.residual_rms),
            ok as u8 as f64,
        ]
    };
    let mut per = Vec::new();
    for c in 0..series.times.len() {
        let (f, ok, _, _) = assess(&series.times[c], &series.columns[c][k]);
        rows.push(row(c as f64, &f, ok));
        per.push((f, ok));
    }
    // The capsule-averaged D(t) (all capsules share the output times).
    let times = series.times[0].clone();
    let mean: Vec<f64> = (0..times.len())
        .map(|i| {
            series.columns.iter().map(|cols| cols[k][i]).sum::<f64>() / series.columns.len() as f64
        })
        .collect();
    let (avg, avg_ok, avg_doubts, avg_error) = assess(&times, &mean);
    rows.push(row(-1.0, &avg, avg_ok));
    // The per-capsule averages take the converged fits only: one fit whose t_L lies far
    // beyond the run (its D̄ an extrapolation, often by orders of magnitude) would otherwise
    // set the mean of all. `per_capsule.converged` says how many went in, of `N`.
    let trusted: Vec<&analysis::TransientFit> = per
        .iter()
        .filter(|(_, ok)| *ok)
        .filter_map(|(f, _)| f.as_ref())
        .collect();
    let pick = |g: fn(&analysis::TransientFit) -> f64| -> serde_json::Value {
        if trusted.is_empty() {
            return serde_json::Value::Null;
        }
        capsule_average(&trusted.iter().map(|f| g(f)).collect::<Vec<_>>())
            .ok()
            .and_then(|a| serde_json::to_value(a).ok())
            .unwrap_or(serde_json::Value::Null)
    };
    let num = |g: fn(&analysis::TransientFit) -> f64| avg.as_ref().map(g);
    let fit = json!({
        "D_bar": num(|f| f.d_bar), "D_bar_err": num(|f| f.d_bar_err),
        "t_L": num(|f| f.t_l), "t_L_err": num(|f| f.t_l_err),
        "omega": num(|f| f.omega), "omega_err": num(|f| f.omega_err),
        "residual_rms": num(|f| f.residual_rms), "converged": avg_ok,
        "fit_doubts": avg_doubts, "fit_error": avg_error,
        "per_capsule": {
            "D_bar": pick(|f| f.d_bar), "t_L": pick(|f| f.t_l), "omega": pick(|f| f.omega),
            "N": per.len(), "converged": per.iter().filter(|(_, ok)| *ok).count(),
        },
    });
    if let Some(u) = until {
        if !quiet {
            eprint!("fit of t/t* <= {u}: ");
            report_fit(&avg, &avg_error, avg_ok, &avg_doubts);
        }
        return Ok(fit);
    }
    let mut csv = CsvWriter::create(&dir.join("fit.csv"), &columns)?;
    for r in &rows {
        csv.row(r)?;
    }
    let summary_path = dir.join("summary.json");
    let mut summary: serde_json::Value = match std::fs::read_to_string(&summary_path) {
        Ok(t) => serde_json::from_str(&t)
            .with_context(|| format!("parsing {}", summary_path.display()))?,
        Err(_) => json!({}),
    };
    if let (Some(s), Some(f)) = (summary.as_object_mut(), fit.as_object()) {
        for (k, v) in f {
            s.insert(k.clone(), v.clone());
        }
    }
    std::fs::write(&summary_path, serde_json::to_string_pretty(&summary)?)?;
    let plot = vec![analysis::DeformationSeries {
        label: if series.times.len() == 1 {
            "D".into()
        } else {
            format!("⟨D⟩ over {} capsules", series.times.len())
        },
        times,
        values: mean,
        note: match (&avg, &avg_error) {
            (_, Some(e)) => Some(e.clone()),
            (Some(_), None) if !avg_ok => Some(avg_doubts.join("; ")),
            _ => None,
        },
        fit: avg,
    }];
    analysis::plot_deformation(&plot, &dir.join("fit")).context("plotting D(t)")?;
    if !quiet {
        report_fit(&avg, &avg_error, avg_ok, &avg_doubts);
    }
    Ok(fit)
}

/// Steady values of `suspension.csv` (mean over the last fifth, error from block averages)
/// for `summary.json`: the paper's μ_r = 1 + Σ^p_xz/(μγ̇) with Σ^p = Σ^e + Σ^v, the same with
/// the contact stresslet (`mu_r_contact`) and from the walls, Ca_eff = Ca·μ_r, the viscous
/// share Σ^v_xz/Σ^p_xz, and the stress parts. A run written before `mu_r_contact` existed
/// reports it as null.
pub fn steady_summary(dir: &Path, capillary: f64) -> Result<serde_json::Value> {
    let path = dir.join("suspension.csv");
    let table = Table::read(&path)?;
    let col = |name: &str| -> Result<Vec<f64>> {
        table
            .column(name)
            .with_context(|| format!("{}: no column {name}", path.display()))
    };
    let times = col("time")?;
    let steady = |name: &str| -> Result<Average> {
        steady_average(&times, &col(name)?, STEADY_FRACTION)
            .with_context(|| format!("steady value of {name} in {}", path.display()))
    };
    let mu_r = steady("mu_r_stresslet")?;
    let mu_r_wall = steady("mu_r_wall")?;
    let mu_r_contact = table
        .column("mu_r_contact")
        .and_then(|c| steady_average(&times, &c, STEADY_FRACTION).ok());
    let (se, sv, sc, sp) = (
        steady("sxz_elastic")?,
        steady("sxz_viscous")?,
        steady("sxz_contact")?,
        steady("sxz_particle")?,
    );
    Ok(json!({
        "mu_r": mu_r.mean, "mu_r_err": mu_r.err,
        "mu_r_wall": mu_r_wall.mean, "mu_r_wall_err": mu_r_wall.err,
        "mu_r_contact": mu_r_contact.map(|a| a.mean), "mu_r_contact_err": mu_r_contact.map(|a| a.err),
        "Ca_eff": capillary * mu_r.mean,
        "sigma_v_over_sigma_p": sv.mean / sp.mean,
        "stress": {
            "sxz_elastic": se, "sxz_viscous": sv, "sxz_contact": sc, "sxz_particle": sp,
            "n1_particle": steady("n1_particle")?, "n2_particle": steady("n2_particle")?,
        },
    }))
}

/// The fit of the capsule average in one line on the terminal.
fn report_fit(
    avg: &Option<analysis::TransientFit>,
    avg_error: &Option<String>,
    avg_ok: bool,
    avg_doubts: &[String],
) {
    match (avg, avg_error) {
        (Some(a), _) => eprintln!(
            "fit: D_bar = {:.5} ± {:.1e}, t_L = {:.4} ± {:.1e}, omega = {:.4} ± {:.1e} (residual {:.1e}){}",
            a.d_bar, a.d_bar_err, a.t_l, a.t_l_err, a.omega, a.omega_err, a.residual_rms,
            if avg_ok { String::new() } else { format!("; not converged: {}", avg_doubts.join("; ")) }
        ),
        (None, Some(e)) => eprintln!("fit: not done: {e}"),
        (None, None) => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run folder whose `capsules.csv` holds one capsule per (D̄, t_L, ω) with D(t) of the
    /// transient model, sampled every 0.1 t* up to 20 t*.
    fn synthetic_run(tag: &str, capsules: &[(f64, f64, f64)]) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("capsflow-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut text = String::from("step,time,capsule,D\n");
        for i in 0..=200 {
            let t = i as f64 * 0.1;
            for (c, &(d_bar, t_l, omega)) in capsules.iter().enumerate() {
                let d = analysis::transient_model(t, d_bar, t_l, omega);
                text.push_str(&format!("{i},{t},{c},{d}\n"));
            }
        }
        std::fs::write(dir.join("capsules.csv"), text).unwrap();
        dir
    }

    /// The per-capsule averages take the converged fits only. Three capsules load within the
    /// run (D̄ = 0.10, 0.12, 0.14); a fourth loads over t_L = 200 t*, ten runs long, towards
    /// D̄ = 2, so that its fit is an extrapolation: it stays in `fit.csv`, marked unconverged,
    /// and out of ⟨D̄⟩, which is 0.12 (with it the mean would be near 0.6).
    #[test]
    fn per_capsule_averages_leave_out_unconverged_fits() {
        let caps = [
            (0.10, 2.0, 0.5),
            (0.12, 1.5, 0.4),
            (0.14, 2.5, 0.6),
            (2.0, 200.0, 0.5),
        ];
        let dir = synthetic_run("fit-per-capsule", &caps);
        let f = fit_run(&dir, true).unwrap();
        let per = &f["per_capsule"];
        assert_eq!(
            (per["N"].as_u64(), per["converged"].as_u64()),
            (Some(4), Some(3)),
            "{f}"
        );
        let mean = |k: &str| per[k]["mean"].as_f64().unwrap();
        assert!((mean("D_bar") - 0.12).abs() < 1e-5, "{f}");
        assert!((mean("t_L") - 2.0).abs() < 1e-3, "{f}");
        assert!((mean("omega") - 0.5).abs() < 1e-3, "{f}");
        let table = Table::read(&dir.join("fit.csv")).unwrap();
        let ok = table.column("converged").unwrap();
        assert_eq!(&ok[..4], &[1.0, 1.0, 1.0, 0.0]);
        // The slow capsule was fitted (an extrapolated D̄ far from 0.12), not merely unfittable.
        let d_bar = table.column("D_bar").unwrap();
        assert!(d_bar[3].is_finite() && d_bar[3] > 0.5, "{d_bar:?}");
        // None converged: the averages are null, not the mean of extrapolations.
        let slow = synthetic_run(
            "fit-none-converged",
            &[(2.0, 200.0, 0.5), (1.0, 300.0, 0.5)],
        );
        let f = fit_run(&slow, true).unwrap();
        assert!(f["per_capsule"]["D_bar"].is_null(), "{f}");
        assert_eq!(f["per_capsule"]["converged"].as_u64(), Some(0));
        std::fs::remove_dir_all(&dir).unwrap();
        std::fs::remove_dir_all(&slow).unwrap();
    }

    /// `fit --until`: the fit of the samples up to T, written nowhere; a window that holds
    /// the transient gives the same exact parameters, and the full fit still writes its files.
    #[test]
    fn fit_until_fits_the_window_and_writes_nothing() {
        let dir = synthetic_run("fit-until", &[(0.1, 2.0, 0.5)]);
        let _ = std::fs::remove_file(dir.join("fit.csv"));
        let _ = std::fs::remove_file(dir.join("summary.json"));
        for until in [10.0, 15.0] {
            let f = fit_run_until(&dir, Some(until), true).unwrap();
            let get = |k: &str| f[k].as_f64().unwrap();
            assert!((get("D_bar") - 0.1).abs() < 1e-6, "{f}");
            assert!((get("t_L") - 2.0).abs() < 1e-4, "{f}");
            assert!((get("omega") - 0.5).abs() < 1e-4, "{f}");
            assert!(!dir.join("fit.csv").exists() && !dir.join("summary.json").exists());
        }
        // Too short a window for three parameters: no fit, said so, still nothing written.
        let short = fit_run_until(&dir, Some(0.15), true).unwrap();
        assert!(
            short["D_bar"].is_null() && short["fit_error"].is_string(),
            "{short}"
        );
        assert!(fit_run_until(&dir, Some(-1.0), true).is_err());
        let full = fit_run(&dir, true).unwrap();
        assert!((full["D_bar"].as_f64().unwrap() - 0.1).abs() < 1e-6);
        assert!(dir.join("fit.csv").exists() && dir.join("summary.json").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
