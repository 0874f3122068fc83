//! End-to-end tests through the `capsflow` binary: configuration errors and a fluid-only run.

use std::path::PathBuf;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_capsflow"))
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("capsflow-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const GOOD: &str = "[domain]\nsize = [6, 4, 8]\ntau = 0.9\n\n[flow]\nshear_rate = 1e-4\n\n[run]\nsteps = 40\noutput_every = 10\nvtk_every = 20\n";

fn run_with(dir: &std::path::Path, text: &str, extra: &[&str]) -> std::process::Output {
    let cfg = dir.join("c.toml");
    std::fs::write(&cfg, text).unwrap();
    bin()
        .arg("run")
        .arg(&cfg)
        .arg("--out")
        .arg(dir.join("out"))
        .arg("--quiet")
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn each_configuration_error_names_its_key() {
    let dir = tmpdir("errors");
    let cases: &[(&str, &[&str], &[&str])] = &[
        (
            &GOOD.replace("tau = 0.9", "tau = 0.5"),
            &[],
            &["domain.tau", "line 3", "> 0.5"],
        ),
        (
            &GOOD.replace("tau = 0.9", "tau = 0.9\ncolour = 1"),
            &[],
            &["domain.colour", "unknown field", "line 4"],
        ),
        (
            &GOOD.replace("steps = 40", "steps = 4.5"),
            &[],
            &["run.steps", "line 9"],
        ),
        (
            &GOOD.replace("size = [6, 4, 8]", "size = [6, 0, 8]"),
            &[],
            &["domain.size", "at least 1"],
        ),
        (
            GOOD,
            &["--set", "flow.shear_rate=0.05"],
            &["Mach", "flow.shear_rate", "allow_high_mach"],
        ),
        (
            &GOOD.replace("steps = 40", "duration = 2.0"),
            &[],
            &["run.duration", "[capsule]"],
        ),
        (
            GOOD,
            &["--set", "domain.precision=f16"],
            &["domain.precision", "unknown variant"],
        ),
        (
            GOOD,
            &["--set", "run.nonsense=1"],
            &["run.nonsense", "--set"],
        ),
        (
            &GOOD.replace("tau = 0.9", "tau = 0.9\nstreaming = \"ab\""),
            &[],
            &["domain.streaming", "line 4", "`two-lattice`", "`aa`"],
        ),
        // an unknown section from --set names the --set, not the file
        (
            GOOD,
            &["--set", "bogus.key=1"],
            &["from --set bogus.key", "unknown field `bogus`"],
        ),
        (
            GOOD,
            &["--set", "domain.tau=abc"],
            &["from --set domain.tau", "expected f64"],
        ),
        // a step count beyond any run names its key
        (
            GOOD,
            &["--set", "run.steps=9000000000000000000"],
            &["run.steps", "at most 1e15 steps"],
        ),
    ];
    for (text, extra, needles) in cases {
        let out = run_with(&dir, text, extra);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "accepted a bad config: {needles:?}");
        for n in needles.iter() {
            assert!(
                err.contains(n),
                "message for {needles:?} lacks `{n}`: {err}"
            );
        }
    }
}

#[test]
fn a_fluid_run_writes_its_outputs() {
    let dir = tmpdir("run");
    let out = run_with(&dir, GOOD, &["--threads", "2"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let o = dir.join("out");
    let csv = std::fs::read_to_string(o.join("fluid.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "step,time,mass,max_speed,wall_stress_top,wall_stress_bottom"
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 5);
    let last = rows.last().unwrap();
    assert_eq!(last[0], 40.0);
    // Fully developed Couette from the start: wall stress = μγ̇ on both walls.
    let mu_gamma = (0.9 - 0.5) / 3.0 * 1e-4;
    assert!((last[4] / mu_gamma - 1.0).abs() < 1e-9 && (last[5] / mu_gamma - 1.0).abs() < 1e-9);
    assert!((last[2] - 192.0).abs() < 1e-10);
    let resolved = std::fs::read_to_string(o.join("config.resolved.toml")).unwrap();
    assert!(resolved.contains("wall_speed") && resolved.contains("[input.domain]"));
    let pvd = std::fs::read_to_string(o.join("fluid.pvd")).unwrap();
    assert_eq!(pvd.matches("<DataSet").count(), 3);
    let vti = std::fs::read(o.join("vtk/fluid_000000020.vti")).unwrap();
    assert!(String::from_utf8_lossy(&vti[..400]).contains("ImageData"));
}

#[test]
fn bench_prints_json() {
    for streaming in ["two-lattice", "aa"] {
        let out = bin()
            .args([
                "bench",
                "--size",
                "16,12,10",
                "--steps",
                "4",
                "--json",
                "--threads",
                "1",
                "--streaming",
                streaming,
            ])
            .output()
            .unwrap();
        assert!(out.status.success());
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        for k in [
            "mlups",
            "roofline_mlups",
            "roofline_in_place_mlups",
            "bandwidth_gbs",
            "ms_per_step",
            "size",
            "precision",
            "streaming",
            "threads",
        ] {
            assert!(v.get(k).is_some(), "missing {k}");
        }
        assert_eq!(v["threads"], 1);
        assert_eq!(v["streaming"], streaming);
        assert_eq!(v["ms_aa_steps"].is_array(), streaming == "aa");
        assert!(v["mlups"].as_f64().unwrap() > 0.0);
        // The cost of the force and of keeping the step velocity, timed in the same run.
        let ms = v["ms_per_step"].as_f64().unwrap();
        let free = v["force_free_ms_per_step"].as_f64().unwrap();
        assert!(free > 0.0 && v["forced_keeping_velocity_ms_per_step"].as_f64().unwrap() > 0.0);
        let ratio = v["forced_over_force_free"].as_f64().unwrap();
        assert!((ratio - ms / free).abs() < 1e-9 * ratio, "{v}");
    }
    let out = bin()
        .args(["bench", "--streaming", "ab", "--steps", "1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("two-lattice") && err.contains("aa"), "{err}");
}

/// Bad capsule inputs: each names the key, says what is wrong once, and a closed pipe ends
/// `bench` without a panic.
#[test]
fn capsule_input_errors_say_what_is_wrong_once() {
    let dir = tmpdir("capsule-errors");
    let quick = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/quick_capsule.toml");
    let short_off = dir.join("short.off");
    std::fs::write(
        &short_off,
        "OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n",
    )
    .unwrap();
    let mesh = format!("capsule.mesh={:?}", short_off.to_str().unwrap());
    let cases: Vec<(Vec<String>, Vec<&str>)> = vec![
        (
            vec!["run.duration=1e30".into()],
            vec!["run.duration = 1", "t* is 6.000e32 steps", "at most 1e15"],
        ),
        (
            vec!["capsule.mesh=\"meshes/nonexistent.off\"".into()],
            vec![
                "capsule.mesh = \"meshes/nonexistent.off\"",
                "cannot read mesh file",
            ],
        ),
        (
            vec![mesh],
            vec!["announce 4 vertices and 4 faces", "ends after 1 faces"],
        ),
        (
            vec!["capsule.capillary=abc".into()],
            vec!["from --set capsule.capillary"],
        ),
        (
            vec!["ibm.self_mobility_tolerance=0".into()],
            vec!["ibm.self_mobility_tolerance", "between 0 and 1"],
        ),
    ];
    for (sets, needles) in cases {
        let mut c = bin();
        c.arg("run")
            .arg(quick)
            .arg("--out")
            .arg(dir.join("out"))
            .arg("--quiet");
        for s in &sets {
            c.args(["--set", s]);
        }
        let o = c.output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{sets:?}: {err}");
        for n in &needles {
            assert!(err.contains(n), "{sets:?}: message lacks `{n}`: {err}");
        }
        assert!(
            err.matches("os error").count() <= 1,
            "{sets:?}: the reason is repeated: {err}"
        );
    }
    // `capsflow bench | head -c 10`: the pipe closes before the second line
    let mut child = bin()
        .args(["bench", "--size", "8", "--steps", "2", "--membrane", "2"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(o.status.code(), Some(141), "{err}");
}
