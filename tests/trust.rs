//! Outputs a user can trust (issue 20): a fit is `converged` only when it is sane, a run too
//! short to fit keeps its outputs and exits 0, a fresh run into a used folder leaves nothing of
//! the earlier run behind, and `resume` of a finished run changes nothing.

mod common;

use common::{summary, tmpdir};
use std::path::Path;
use std::process::Command;

const QUICK: &str = "examples/quick_capsule.toml";

fn capsflow(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_capsflow"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(args)
        .output()
        .unwrap()
}

fn quick(out: &Path, sets: &[&str]) -> std::process::Output {
    let mut args = vec!["run", QUICK, "--out", out.to_str().unwrap(), "--quiet"];
    for s in sets {
        args.push("--set");
        args.push(s);
    }
    capsflow(&args)
}

fn doubts(s: &serde_json::Value) -> Vec<String> {
    s["fit_doubts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect()
}

/// 0.1 t* (3 samples): the run succeeds and says the fit was not made; 1 t*: the loading time
/// is longer than the run, so the fit is not converged and says why; a capsule that starts
/// deformed (the biconcave mesh, D(0) = 0.51) is not fitted as if it started spherical.
#[test]
fn fits_are_converged_only_when_they_can_be_trusted() {
    let dir = tmpdir("trust", "fits");
    let short = dir.join("short");
    let o = quick(&short, &["run.duration=0.1"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&short);
    assert_eq!(s["converged"], false);
    assert!(s["D_bar"].is_null());
    assert!(s["fit_error"].as_str().unwrap().contains("too few samples"));
    assert!(s["D"]["mean"].is_number(), "the steady values stand");
    assert!(short.join("fit.png").exists() && short.join("capsules.csv").exists());
    // provenance: the build and the run, in summary.json and config.resolved.toml
    let p = &s["provenance"];
    assert_eq!(p["capsflow_version"], env!("CARGO_PKG_VERSION"));
    assert!(p["git_commit"].as_str().is_some_and(|c| !c.is_empty()));
    assert!(p["date"].as_str().unwrap().ends_with('Z'));
    assert!(p["command_line"]
        .as_array()
        .unwrap()
        .iter()
        .any(|a| a == "run.duration=0.1"));
    assert!(p["threads"].as_u64().unwrap() >= 1 && p["ranks"] == 1);
    let resolved = std::fs::read_to_string(short.join("config.resolved.toml")).unwrap();
    assert!(resolved.contains("[provenance]") && resolved.contains("git_commit"));

    let cut = dir.join("cut");
    assert!(quick(&cut, &["run.duration=1.0"]).status.success());
    let s = summary(&cut);
    assert_eq!(s["converged"], false);
    assert!(s["t_L"].as_f64().unwrap() > 1.0);
    assert!(
        doubts(&s).iter().any(|d| d.contains("exceeds the run")),
        "{:?}",
        doubts(&s)
    );

    let rbc = dir.join("rbc");
    let o = quick(
        &rbc,
        &[
            "run.duration=1.0",
            "capsule.mesh=\"meshes/rbc_biconcave.off\"",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&rbc);
    assert_eq!(s["converged"], false);
    assert!(
        doubts(&s).iter().any(|d| d.contains("start spherical")),
        "{:?}",
        doubts(&s)
    );
}

/// A fresh run into a folder that holds an earlier run removes that run's snapshots (and its
/// other outputs) first; `resume` of a finished run leaves every file as it was.
#[test]
fn reruns_start_clean_and_finished_runs_are_not_resumed() {
    let dir = tmpdir("trust", "rerun");
    let out = dir.join("run");
    let long = [
        "run.duration=0.6",
        "run.vtk_every=0.2",
        "run.checkpoint_every=0.3",
    ];
    assert!(quick(&out, &long).status.success());
    let snaps = |p: &Path| std::fs::read_dir(p.join("vtk")).unwrap().count();
    assert_eq!(snaps(&out), 8, "fluid and membrane at 0, 0.2, 0.4, 0.6");
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    assert!(quick(
        &out,
        &[
            "run.duration=0.2",
            "run.vtk_every=1.0",
            "run.checkpoint_every=0.1"
        ]
    )
    .status
    .success());
    assert_eq!(snaps(&out), 2, "only the new run's snapshots at t = 0");
    assert_eq!(
        std::fs::read_to_string(out.join("notes.txt")).unwrap(),
        "mine"
    );

    let before: Vec<(String, Vec<u8>)> = ["summary.json", "capsules.csv", "fit.csv"]
        .iter()
        .map(|f| (f.to_string(), std::fs::read(out.join(f)).unwrap()))
        .collect();
    let o = capsflow(&["resume", out.to_str().unwrap(), "--quiet"]);
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("already complete"));
    for (f, b) in before {
        assert_eq!(std::fs::read(out.join(&f)).unwrap(), b, "{f} changed");
    }
}

/// A batch job (stderr not a terminal): a start line, progress lines at the configured
/// interval with step, t/t*, rate and ETA, and an end line.
#[test]
fn batch_jobs_get_plain_progress_lines() {
    let dir = tmpdir("trust", "batch");
    let out = dir.join("run");
    let o = capsflow(&[
        "run",
        QUICK,
        "--out",
        out.to_str().unwrap(),
        "--set",
        "run.duration=3",
        "--set",
        "run.progress_every_s=0.0001",
    ]);
    assert!(o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("start: steps 0 to 1800, t* = 600 steps"),
        "{err}"
    );
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("step ")).collect();
    assert!(lines.len() > 10, "{err}");
    assert!(
        lines
            .iter()
            .all(|l| l.contains("steps/s") && l.contains("ETA") && l.contains("<D>")),
        "{err}"
    );
    assert!(err.contains("finished: 1801 steps in"), "{err}");
    let bad = capsflow(&[
        "run",
        QUICK,
        "--out",
        out.to_str().unwrap(),
        "--set",
        "run.progress_every_s=0",
    ]);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("run.progress_every_s"));
}

/// Hopeless inputs are named before a step is made: with `--strict` the run refuses (and
/// writes nothing), without it it warns; the plan says steps, t*, k_S and the mesh edge.
#[test]
fn hopeless_inputs_warn_and_strict_refuses() {
    let dir = tmpdir("trust", "plan");
    for (set, needle) in [
        ("domain.tau=0.500001", "τ = 0.500001"),
        ("capsule.capillary=1e-6", "t* = 0.00 steps"),
        ("capsule.mesh=2", "mean edge is 2.911 Δx"),
        ("capsule.capillary=1e6", "months on one machine"),
    ] {
        let out = dir.join("strict");
        let o = capsflow(&[
            "run",
            QUICK,
            "--out",
            out.to_str().unwrap(),
            "--strict",
            "--set",
            set,
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{set}: {err}");
        assert!(
            err.contains("--strict") && err.contains(needle),
            "{set}: {err}"
        );
        assert!(!out.exists(), "{set}: --strict wrote {}", out.display());
    }
    let out = dir.join("warned");
    let o = capsflow(&[
        "run",
        QUICK,
        "--out",
        out.to_str().unwrap(),
        "--set",
        "capsule.mesh=2",
        "--set",
        "run.duration=0.1",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("warning: the mesh's mean edge is 2.911 Δx"),
        "{err}"
    );
    assert!(
        err.contains("plan: 60 steps, t* = 600.0 steps, k_S = 1.389e-3"),
        "{err}"
    );
    assert!(err.contains("estimate:"), "{err}");
}
