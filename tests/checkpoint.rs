//! Checkpoint and resume through the `capsflow` binary (issue 7): a run stopped, killed or
//! terminated and then resumed ends with exactly the outputs of an uninterrupted run.

use capsflow::io::checkpoint::Checkpoint;
use rand::{RngExt, SeedableRng};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// 24³ box, R = 4 (mesh 6: 720 faces), Bq = 1 with the bending viscosity on (so the Maxwell
/// and hinge states matter), 2.5 t* = 2400 steps, rows every 0.1 t*, snapshots every t*,
/// checkpoints every 0.25 t* (240 steps).
const CONFIG: &str = "[domain]\nsize = [24, 24, 24]\ntau = 1.0\n\n[flow]\nreynolds = 0.02\n\n\
[capsule]\nradius = 4.0\nmesh = 6\ncapillary = 0.2\nboussinesq = 1.0\nhinge_viscosity = 0.25\n\n\
[run]\nduration = 2.5\noutput_every = 0.1\nvtk_every = 1.0\ncheckpoint_every = 0.25\n";
const STEPS: u64 = 2400;
const CK_EVERY: u64 = 240;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_capsflow"))
}

fn root() -> &'static PathBuf {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    ROOT.get_or_init(|| {
        let d = std::env::temp_dir().join(format!("capsflow-ckpt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("c.toml"), CONFIG).unwrap();
        d
    })
}

fn fresh(name: &str) -> PathBuf {
    let d = root().join(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn run_cmd(out: &Path, threads: usize) -> Command {
    let mut c = bin();
    c.arg("run")
        .arg(root().join("c.toml"))
        .arg("--out")
        .arg(out)
        .arg("--quiet")
        .arg("--threads")
        .arg(threads.to_string());
    c
}

fn resume(dir: &Path, threads: usize) -> Output {
    bin()
        .arg("resume")
        .arg(dir)
        .arg("--quiet")
        .arg("--threads")
        .arg(threads.to_string())
        .output()
        .unwrap()
}

fn ok(o: &Output, what: &str) {
    assert!(
        o.status.success(),
        "{what} failed ({}): {}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
}

/// The uninterrupted run (2 threads), shared by all tests.
fn reference() -> &'static PathBuf {
    static REF: OnceLock<PathBuf> = OnceLock::new();
    REF.get_or_init(|| {
        let d = fresh("reference");
        ok(&run_cmd(&d, 2).output().unwrap(), "reference run");
        d
    })
}

fn final_checkpoint(dir: &Path) -> PathBuf {
    dir.join("checkpoints")
        .join(format!("ckpt_{STEPS:012}.bin"))
}

/// The outputs that must be bitwise those of the reference.
fn assert_same_as_reference(dir: &Path, what: &str) {
    let r = reference();
    for f in [
        "capsules.csv",
        "fluid.csv",
        "fluid.pvd",
        "membranes.pvd",
        "fit.csv",
    ] {
        let a = std::fs::read(r.join(f)).unwrap();
        let b = std::fs::read(dir.join(f)).unwrap_or_else(|e| panic!("{what}: {f}: {e}"));
        assert!(a == b, "{what}: {f} differs from the uninterrupted run");
    }
    for step in [0, 960, 1920] {
        for f in [
            format!("vtk/membranes_{step:09}.vtp"),
            format!("vtk/fluid_{step:09}.vti"),
        ] {
            assert!(
                std::fs::read(r.join(&f)).unwrap() == std::fs::read(dir.join(&f)).unwrap(),
                "{what}: {f} differs"
            );
        }
    }
    let a = std::fs::read(final_checkpoint(r)).unwrap();
    let b = std::fs::read(final_checkpoint(dir)).unwrap();
    assert!(
        a == b,
        "{what}: the final checkpoint differs (state not bitwise the same)"
    );
    // Each output step once, in order, whole rows.
    let text = std::fs::read_to_string(dir.join("fluid.csv")).unwrap();
    let steps: Vec<u64> = text
        .lines()
        .skip(1)
        .map(|l| {
            assert_eq!(l.split(',').count(), 6, "{what}: torn row `{l}`");
            l.split(',').next().unwrap().parse().unwrap()
        })
        .collect();
    assert!(
        steps.windows(2).all(|w| w[0] < w[1]),
        "{what}: repeated rows"
    );
    assert_eq!(steps.last(), Some(&STEPS));
}

#[test]
fn stop_and_resume_is_bitwise_the_uninterrupted_run_with_any_thread_count() {
    let t = Instant::now();
    // Stopped between checkpoints (the checkpoint of the stop step is used), resumed with the
    // same and with another thread count.
    for (k, threads_a, threads_b) in [(1000, 2, 2), (1300, 1, 2), (500, 2, 1)] {
        let d = fresh(&format!("stop{k}"));
        let o = run_cmd(&d, threads_a)
            .arg("--stop-at-step")
            .arg(k.to_string())
            .output()
            .unwrap();
        ok(&o, "stopped run");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("capsflow resume"), "{err}");
        assert!(
            !d.join("summary.json").exists(),
            "a stopped run must not fit"
        );
        let rows = std::fs::read_to_string(d.join("fluid.csv")).unwrap();
        let last: u64 = rows
            .lines()
            .last()
            .unwrap()
            .split(',')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!(last <= k, "rows after the stop step");
        ok(&resume(&d, threads_b), "resume");
        assert_same_as_reference(
            &d,
            &format!("stop at {k}, threads {threads_a} -> {threads_b}"),
        );
        // Resuming a finished run redoes nothing and changes nothing.
        ok(&resume(&d, 1), "resume of a finished run");
        assert_same_as_reference(&d, "resume of a finished run");
    }
    eprintln!("stop/resume: {:.1} s", t.elapsed().as_secs_f64());
}

#[test]
fn a_finished_run_extended_by_resume_is_bitwise_the_longer_run() {
    // 1.5 t* (1440 steps, on the row cadence of 96 steps), finished and fitted, then taken
    // on to 2 t* with `resume --steps` and to the reference's 2.5 t* with `resume --duration`.
    let d = fresh("extend");
    let o = run_cmd(&d, 2)
        .args(["--set", "run.duration=1.5"])
        .output()
        .unwrap();
    ok(&o, "short run");
    let short: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("summary.json")).unwrap()).unwrap();
    assert_eq!(short["steps"].as_u64(), Some(1440));
    // A run cannot be shortened, and the error says so before anything changes.
    let o = bin()
        .arg("resume")
        .arg(&d)
        .args(["--quiet", "--duration", "1.0"])
        .output()
        .unwrap();
    assert!(!o.status.success(), "shortening must fail");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--steps/--duration") && err.contains("1440"),
        "{err}"
    );
    // `--steps` on a run that counts in t*: step 1920 is 2 t*, and the intervals stay in t*.
    let o = bin()
        .arg("resume")
        .arg(&d)
        .args(["--quiet", "--threads", "2", "--steps", "1920"])
        .output()
        .unwrap();
    ok(&o, "extension by --steps");
    let mid: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("summary.json")).unwrap()).unwrap();
    assert_eq!(mid["steps"].as_u64(), Some(1920));
    let o = bin()
        .arg("resume")
        .arg(&d)
        .args(["--quiet", "--threads", "1", "--duration", "2.5"])
        .output()
        .unwrap();
    ok(&o, "extension");
    assert_same_as_reference(&d, "1.5 t* extended to 2.5 t*");
    let long: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("summary.json")).unwrap()).unwrap();
    assert_eq!(long["steps"].as_u64(), Some(STEPS));
    let resolved = std::fs::read_to_string(d.join("config.resolved.toml")).unwrap();
    assert!(resolved.contains("duration = 2.5"), "{resolved}");
}

#[test]
fn a_run_killed_at_random_moments_resumes_to_the_same_outputs() {
    let t = Instant::now();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let d = fresh("killed");
    let mut kills_mid_run = 0;
    // First a fresh run, then resumes, each killed after a random 0.3–1.5 s.
    for round in 0..3 {
        let mut child = if round == 0 {
            run_cmd(&d, 1).spawn().unwrap()
        } else {
            bin()
                .arg("resume")
                .arg(&d)
                .arg("--quiet")
                .arg("--threads")
                .arg("1")
                .spawn()
                .unwrap()
        };
        std::thread::sleep(Duration::from_millis(rng.random_range(300..1500)));
        if child.try_wait().unwrap().is_none() {
            kills_mid_run += 1;
        }
        child.kill().unwrap_or(()); // SIGKILL
        let _ = child.wait();
    }
    // The first kill (≤ 1.5 s into a run of ~2 s or more) lands mid-run.
    assert!(
        kills_mid_run >= 1,
        "every kill came after the run had ended"
    );
    ok(&resume(&d, 2), "resume after kill -9");
    assert_same_as_reference(&d, "killed and resumed");
    eprintln!(
        "kill -9: {kills_mid_run} of 3 kills landed mid-run; {:.1} s",
        t.elapsed().as_secs_f64()
    );
}

/// A run killed after its final checkpoint but before its end-of-run outputs were all written
/// (the summary first, then the fit): `resume` writes what is missing, and the run's files are
/// those of the uninterrupted run.
#[test]
fn a_run_killed_before_its_end_outputs_resumes_to_them() {
    let d = fresh("end-outputs");
    ok(&run_cmd(&d, 2).output().unwrap(), "run");
    for missing in [&["fit.csv"][..], &["summary.json", "fit.csv"]] {
        for f in missing {
            std::fs::remove_file(d.join(f)).unwrap();
        }
        ok(&resume(&d, 1), "resume of an unfinished end");
        assert!(d.join("summary.json").exists(), "{missing:?}: no summary");
        assert_same_as_reference(&d, &format!("{missing:?} written by resume"));
    }
}

#[test]
fn a_damaged_newest_checkpoint_is_skipped_for_the_previous_one() {
    let d = fresh("damaged");
    let k = 3 * CK_EVERY + 40;
    ok(
        &run_cmd(&d, 1)
            .arg("--stop-at-step")
            .arg(k.to_string())
            .output()
            .unwrap(),
        "stopped run",
    );
    let newest = d.join("checkpoints").join(format!("ckpt_{k:012}.bin"));
    let mut b = std::fs::read(&newest).unwrap();
    let at = b.len() / 3;
    b[at] ^= 0x01;
    std::fs::write(&newest, b).unwrap();
    let o = resume(&d, 2);
    ok(&o, "resume past a damaged checkpoint");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("skipping checkpoint") && err.contains("checksum"),
        "{err}"
    );
    assert_same_as_reference(&d, "resumed from the previous checkpoint");
}

#[test]
fn truncated_and_foreign_checkpoints_are_errors_not_panics() {
    let base = reference();
    for (name, damage) in [("truncated", 0usize), ("foreign", 1), ("empty", 2)] {
        let d = fresh(&format!("bad-{name}"));
        let ck = d.join("checkpoints");
        std::fs::create_dir_all(&ck).unwrap();
        let good = std::fs::read(final_checkpoint(base)).unwrap();
        let bytes = match damage {
            0 => good[..good.len() / 2].to_vec(),
            1 => b"<?xml version=\"1.0\"?>\n<VTKFile/>\n".to_vec(),
            _ => Vec::new(),
        };
        std::fs::write(ck.join("ckpt_000000000240.bin"), bytes).unwrap();
        let o = resume(&d, 1);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{name}: {err}");
        assert!(
            err.contains("no valid checkpoint") && !err.contains("panicked"),
            "{name}: {err}"
        );
    }
    let o = resume(&fresh("bad-none"), 1);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("checkpoint") && !err.contains("panicked"),
        "{err}"
    );
}

#[test]
fn sigterm_writes_a_checkpoint_and_resume_completes_the_run() {
    signal_stops_cleanly("TERM", 15);
}

#[test]
fn sigint_writes_a_checkpoint_and_resume_completes_the_run() {
    signal_stops_cleanly("INT", 2);
}

fn signal_stops_cleanly(sig: &str, number: i32) {
    let d = fresh(&format!("sig{sig}"));
    let child = run_cmd(&d, 1)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for the first scheduled checkpoint after step 0, then terminate.
    let first = d
        .join("checkpoints")
        .join(format!("ckpt_{CK_EVERY:012}.bin"));
    let t = Instant::now();
    while !first.exists() {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "no checkpoint appeared"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let st = Command::new("kill")
        .arg(format!("-{sig}"))
        .arg(child.id().to_string())
        .status()
        .unwrap();
    assert!(st.success());
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(128 + number), "{err}");
    assert!(
        err.contains(&format!("SIG{sig}"))
            && err.contains("checkpoint written")
            && err.contains("capsflow resume"),
        "{err}"
    );
    // The checkpoint of the step the signal interrupted is the newest one.
    let mut steps: Vec<u64> = std::fs::read_dir(d.join("checkpoints"))
        .unwrap()
        .filter_map(|e| {
            let n = e.unwrap().file_name().into_string().unwrap();
            n.strip_prefix("ckpt_")?.strip_suffix(".bin")?.parse().ok()
        })
        .collect();
    steps.sort();
    let stopped = *steps.last().unwrap();
    assert!((CK_EVERY..STEPS).contains(&stopped), "{steps:?}");
    assert!(err.contains(&format!("after step {stopped}")), "{err}");
    ok(&resume(&d, 2), "resume after the signal");
    assert_same_as_reference(&d, &format!("SIG{sig} and resumed"));
}

#[test]
fn a_fluid_only_run_resumes_bitwise() {
    let dir = fresh("fluid");
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("f.toml");
    std::fs::write(
        &cfg,
        "[domain]\nsize = [8, 6, 12]\ntau = 0.8\n\n[flow]\nshear_rate = 1e-3\ninitial = \"rest\"\n\n\
         [run]\nsteps = 300\noutput_every = 10\nvtk_every = 100\ncheckpoint_every = 50\n",
    )
    .unwrap();
    let run = |out: &Path, extra: &[&str]| {
        let o = bin()
            .arg("run")
            .arg(&cfg)
            .arg("--out")
            .arg(out)
            .arg("--quiet")
            .args(extra)
            .output()
            .unwrap();
        ok(&o, "fluid run");
    };
    // The uninterrupted two-lattice run against a stopped (at an odd step: the AA pattern's
    // swapped layout) and resumed run of each streaming pattern: the same outputs.
    for prec in ["f64", "f32"] {
        let a = dir.join(format!("a-{prec}"));
        let set = format!("domain.precision={prec}");
        run(&a, &["--threads", "2", "--set", &set]);
        for streaming in ["two-lattice", "aa"] {
            let b = dir.join(format!("b-{prec}-{streaming}"));
            let s = format!("domain.streaming={streaming}");
            run(
                &b,
                &[
                    "--threads",
                    "1",
                    "--set",
                    &set,
                    "--set",
                    &s,
                    "--stop-at-step",
                    "123",
                ],
            );
            ok(&resume(&b, 2), "fluid resume");
            for f in ["fluid.csv", "fluid.pvd", "vtk/fluid_000000200.vti"] {
                assert!(
                    std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap(),
                    "{prec} {streaming}: {f} differs"
                );
            }
            // The checkpoints differ in the configuration text they carry, not in the state.
            let ck = "checkpoints/ckpt_000000000300.bin";
            let (ca, cb) = (
                Checkpoint::read(&a.join(ck)).unwrap(),
                Checkpoint::read(&b.join(ck)).unwrap(),
            );
            assert!(
                ca.populations == cb.populations && ca.step == cb.step,
                "{prec} {streaming}: final checkpoint state differs"
            );
        }
    }
}
