//! Distributed runs through `mpirun` (feature `mpi`; `.ci/run` installs Open MPI and runs
//! `cargo test --release --features mpi --test mpi`). The binary is started on 1, 2 and 4 ranks
//! (oversubscribed on a small machine) and every file it writes must be bitwise the serial
//! run's; a run stopped on 2 ranks resumes on 1 and on 4 to the same files.
#![cfg(feature = "mpi")]

mod common;

use common::distributed::{
    assert_same, assert_same_as_serial, copy_dir, files, perturb_checkpoint, without_snapshots,
    SIZE,
};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const CONFIG: &str = "[domain]\nsize = [20, 12, 10]\ntau = 0.8\nboundary_z = \"walls\"\n\n\
[flow]\nshear_rate = 2e-3\ninitial = \"rest\"\nbody_force = [0.0, 2e-6, 1e-7]\n\n\
[run]\nsteps = 300\noutput_every = 50\nvtk_every = 150\ncheckpoint_every = 100\n";

fn root() -> PathBuf {
    let d = std::env::temp_dir().join(format!("capsflow-mpi-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn fresh(name: &str) -> PathBuf {
    let d = root().join(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// `capsflow ARGS` on `ranks` MPI ranks (1: without mpirun), one thread each.
fn capsflow(ranks: usize, args: &[&str]) -> Output {
    let bin = env!("CARGO_BIN_EXE_capsflow");
    let mut c = if ranks == 1 {
        Command::new(bin)
    } else {
        let mut c = Command::new("mpirun");
        c.args(["--oversubscribe", "-np", &ranks.to_string()])
            // Checkpoints gathered in messages of 1000 bytes: hundreds per rank, so the
            // chunked gather (the path a 256³ checkpoint takes) is what every test runs.
            .args(["-x", "CAPSFLOW_MPI_CHUNK_BYTES", bin])
            .env("CAPSFLOW_MPI_CHUNK_BYTES", "1000")
            // Containers and CI run as root, which Open MPI refuses unless told.
            .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
            .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1");
        c
    };
    // Each mpirun gets its own session-directory base: the tests run at once, and Open MPI's
    // launchers racing to create the shared /tmp/ompi.HOST.UID failed one of them ("mkdir ...:
    // File exists", orte_session_dir failed).
    static CALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let tmp = std::env::temp_dir().join(format!(
        "capsflow-mpi-{}-{}",
        std::process::id(),
        CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&tmp).unwrap();
    let o = c
        .env("TMPDIR", &tmp)
        .env("OMPI_MCA_orte_tmpdir_base", &tmp)
        .args(args)
        .args(["--quiet", "--threads", "1"])
        .output()
        .unwrap();
    let _ = std::fs::remove_dir_all(&tmp);
    o
}

fn ok(o: Output, what: &str) {
    assert!(
        o.status.success(),
        "{what}: {}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

fn run(ranks: usize, cfg: &Path, out: &Path, extra: &[&str]) {
    let mut args = vec!["run", cfg.to_str().unwrap(), "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    ok(capsflow(ranks, &args), &format!("run on {ranks} ranks"));
}

fn resume(ranks: usize, dir: &Path) {
    ok(
        capsflow(ranks, &["resume", dir.to_str().unwrap()]),
        &format!("resume on {ranks} ranks"),
    );
}

fn config_file() -> PathBuf {
    let p = root().join("fluid.toml");
    std::fs::write(&p, CONFIG).unwrap();
    p
}

#[test]
fn runs_on_two_four_and_eight_ranks_write_bitwise_the_serial_files() {
    let cfg = config_file();
    let serial = fresh("serial");
    run(1, &cfg, &serial, &[]);
    let want = files(&serial);
    // On 8 ranks the automatic split of 20 × 12 × 10 is 4 x 2 blocks (walls on half the ranks).
    for ranks in [2, 4, 8] {
        let dir = fresh(&format!("ranks-{ranks}"));
        run(ranks, &cfg, &dir, &[]);
        assert_same_as_serial(&want, &dir, SIZE, &format!("{ranks} ranks"));
    }
}

#[test]
fn a_varied_flow_stopped_on_two_ranks_resumes_on_one_and_on_four_to_the_same_files() {
    // A serial run's files up to step 100, its checkpoint replaced by a flow that varies along
    // y (a uniform shear alone would hide a broken halo).
    let cfg = config_file();
    let base = fresh("varied-base");
    run(1, &cfg, &base, &["--stop-at-step", "100"]);
    perturb_checkpoint(&base);
    // The whole continuation serially, and on 2 ranks stopped at 200 then resumed on 1 and 4.
    let whole = fresh("varied-whole");
    copy_dir(&base, &whole);
    resume(1, &whole);
    let want = without_snapshots(files(&whole));
    for later in [1, 4] {
        let dir = fresh(&format!("varied-{later}"));
        copy_dir(&base, &dir);
        ok(
            capsflow(
                2,
                &["resume", dir.to_str().unwrap(), "--stop-at-step", "200"],
            ),
            "resume on 2 ranks, stopping at 200",
        );
        resume(later, &dir);
        let got = without_snapshots(files(&dir));
        assert_same(
            &want,
            &got,
            &format!("stopped on 2 ranks, resumed on {later}"),
        );
    }
}

/// Four capsules placed at random in 24³ between walls, R = 4, Bq = 1, the 4-point kernel:
/// 0.6 t*, rows every 0.1 t*, snapshots and checkpoints every 0.3 t*.
const SUSPENSION: &str = "[domain]\nsize = [24, 24, 24]\ntau = 1.0\n[flow]\nreynolds = 0.1\n\
[capsule]\nradius = 4.0\nmesh = 6\ncapillary = 0.2\nboussinesq = 1.0\n\
[suspension]\ncount = 4\npacking = \"random\"\nseed = 5\n[ibm]\nkernel = \"peskin4\"\n\
[run]\nduration = 0.6\noutput_every = 0.1\nvtk_every = 0.3\ncheckpoint_every = 0.3\n";

/// `summary.json` without its wall-clock time, in place.
fn drop_wall_clock(dir: &Path) {
    let p = dir.join("summary.json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    v.as_object_mut().unwrap().remove("wall_clock_s");
    std::fs::write(&p, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
}

#[test]
fn suspension_runs_on_two_and_four_ranks_write_bitwise_the_serial_files() {
    let cfg = root().join("suspension.toml");
    std::fs::write(&cfg, SUSPENSION).unwrap();
    let serial = fresh("susp-serial");
    run(1, &cfg, &serial, &[]);
    drop_wall_clock(&serial);
    let want = files(&serial);
    for ranks in [2, 4] {
        let dir = fresh(&format!("susp-{ranks}"));
        run(ranks, &cfg, &dir, &[]);
        drop_wall_clock(&dir);
        assert_same_as_serial(&want, &dir, [24, 24, 24], &format!("{ranks} ranks"));
    }
    // Stopped on 2 ranks, resumed on 1 and on 4: the same rows, summary and fit.
    for later in [1, 4] {
        let dir = fresh(&format!("susp-stop-{later}"));
        run(2, &cfg, &dir, &["--stop-at-step", "40"]);
        resume(later, &dir);
        drop_wall_clock(&dir);
        assert_same(
            &without_snapshots(want.clone()),
            &without_snapshots(files(&dir)),
            &format!("stopped on 2 ranks, resumed on {later}"),
        );
    }
}

/// The suspension in 2 x 2 blocks on 4 ranks: its capsules cross the corners of the blocks.
#[test]
fn a_suspension_in_two_by_two_blocks_writes_bitwise_the_serial_files() {
    let cfg = root().join("suspension-blocks.toml");
    let text = SUSPENSION.replacen("[domain]\n", "[domain]\nblocks = [1, 2, 2]\n", 1);
    std::fs::write(&cfg, text).unwrap();
    let serial = fresh("susp-blocks-serial");
    run(1, &cfg, &serial, &[]);
    drop_wall_clock(&serial);
    let dir = fresh("susp-blocks-4");
    run(4, &cfg, &dir, &[]);
    drop_wall_clock(&dir);
    assert_same_as_serial(&files(&serial), &dir, [24, 24, 24], "2 x 2 blocks");
}

#[test]
fn slabs_thinner_than_the_kernel_reach_are_refused_with_what_fits() {
    let cfg = root().join("thin.toml");
    std::fs::write(&cfg, SUSPENSION).unwrap();
    let out = fresh("thin");
    // 24 rows in 9 y-slabs: slabs of 2 rows, the 4-point kernel reaches 3.
    let o = capsflow(
        9,
        &[
            "run",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--set",
            "domain.blocks=[1,9,1]",
        ],
    );
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("use at most 8 ranks"), "{err}");
}
