"""The Python package against the command line: run and load, the stepping API bitwise,
exceptions, checkpoint/resume."""

import filecmp
import json
import os
import subprocess

import numpy as np
import pandas as pd
import pytest

import capsflow
from conftest import QUICK, SHORT, capsflow_command, sets

# Files whose bytes must be identical between two runs of the same configuration (the
# summary and resolved config hold wall-clock times and command lines).
SAME = ["capsules.csv", "suspension.csv", "fluid.csv", "fit.csv", "membranes.pvd", "fluid.pvd"]


def same_outputs(a, b):
    """Asserts that the runs in folders a and b wrote the same bytes (CSV, fit, every VTK
    snapshot)."""
    for name in SAME:
        assert filecmp.cmp(os.path.join(a, name), os.path.join(b, name), shallow=False), name
    snaps_a = sorted(os.listdir(os.path.join(a, "vtk")))
    snaps_b = sorted(os.listdir(os.path.join(b, "vtk")))
    assert snaps_a == snaps_b and len(snaps_a) == 6  # steps 0, 60, 120; membranes and fluid
    for s in snaps_a:
        assert filecmp.cmp(os.path.join(a, "vtk", s), os.path.join(b, "vtk", s), shallow=False), s


def test_run_equals_cli_bitwise(cli_run, py_run):
    same_outputs(cli_run, py_run.dir)


CARGO_BINARY = os.path.join(os.path.dirname(QUICK), "..", "target", "release", "capsflow")


@pytest.mark.skipif(
    not os.path.exists(CARGO_BINARY), reason="no cargo-built binary (cargo build --release)"
)
def test_wheel_equals_the_cargo_binary_bitwise(py_run, tmp_path):
    """The wheel is built with its own release profile (no LTO, 16 codegen units); the
    cargo-built `capsflow` (thin LTO, one unit) must write the same bytes all the same."""
    out = tmp_path / "cargo"
    cmd = [CARGO_BINARY, "run", QUICK, "--out", str(out), "--quiet", "--threads", "2"]
    subprocess.run(cmd + sets(SHORT), check=True)
    same_outputs(str(out), py_run.dir)


def test_load_tables_and_summary(py_run):
    run = capsflow.load(py_run.dir)
    assert run.finished
    assert run.summary["steps"] == 120
    caps = run.capsules
    assert isinstance(caps, pd.DataFrame)
    assert list(caps.columns[:8]) == ["step", "time", "capsule", "D", "theta", "r1", "r2", "r3"]
    assert list(caps["step"]) == [0, 30, 60, 90, 120]
    assert caps["time"].iloc[-1] == pytest.approx(0.2)
    # a capsule in shear deforms from the sphere
    assert caps["D"].iloc[0] < 1e-6 < caps["D"].iloc[-1]
    assert {"mean_D", "mu_r_stresslet", "sxz_particle"} <= set(run.suspension.columns)
    assert list(run.fluid.columns) == [
        "step", "time", "mass", "max_speed", "wall_stress_top", "wall_stress_bottom"
    ]
    assert {"capsule", "D_bar", "t_L", "omega", "converged"} <= set(run.fit.columns)
    assert -1 in set(run.fit["capsule"])
    for key in ("D_bar", "t_L", "omega", "mu_r", "provenance"):
        assert key in run.summary


def test_load_without_pandas(py_run, monkeypatch):
    import capsflow._run as runmod

    monkeypatch.setattr(runmod, "_pandas", lambda: None)
    run = capsflow.load(py_run.dir)
    caps = run.capsules
    assert isinstance(caps, dict) and isinstance(caps["D"], np.ndarray)
    np.testing.assert_array_equal(caps["D"], py_run.capsules["D"].to_numpy())


def test_membranes_and_fluid_field(py_run, cli_run):
    run = capsflow.load(py_run.dir)
    assert run.membrane_steps() == [0, 60, 120]
    m = run.membranes()
    assert m.step == 120
    assert m.nodes.shape == (642, 3) and m.faces.shape == (1280, 3)
    assert m.faces.max() == 641
    assert set(m.fields) >= {"energy_density", "I1", "I2", "area_ratio", "elastic_tension"}
    assert m.fields["energy_density"].shape == (1280,)
    m0 = run.membranes(0)
    # the rest shape is a sphere of radius 5 about the box centre
    r = np.linalg.norm(m0.nodes - m0.nodes.mean(axis=0), axis=1)
    assert np.allclose(r, r.mean(), rtol=1e-2) and 4.5 < r.mean() < 5.5
    f = run.fluid_field()
    assert f.velocity.shape == (32, 32, 32, 3) and f.density.shape == (32, 32, 32)
    # Couette flow: u_x grows with z, about the same in every x, y
    ux = f.velocity[..., 0].mean(axis=(0, 1))
    assert ux[-1] > 0 > ux[0]
    assert np.all(np.diff(ux) > 0)
    with pytest.raises(capsflow.CapsflowError, match="no membrane snapshot at step 7"):
        run.membranes(7)


def test_stepping_equals_cli_bitwise(cli_run, tmp_path):
    """sim.step in uneven pieces writes what `capsflow run` writes, bit for bit, and its
    state after the last step is that of the run's last snapshot."""
    out = str(tmp_path / "steps")
    sim = capsflow.Simulation(QUICK, out=out, threads=2, **SHORT)
    assert sim.step_count == 0 and sim.time == 0.0 and sim.total_steps == 120
    for n in (1, 29, 7, 44, 39):
        sim.step(n)
    assert sim.step_count == 120 and sim.finished
    assert sim.time == pytest.approx(0.2)
    same_outputs(cli_run, out)
    last = capsflow.load(cli_run).membranes(120)
    np.testing.assert_array_equal(sim.capsules[0].nodes, last.nodes)
    # the shape and stresslet are those of the run's last row, bitwise
    row = capsflow.load(cli_run).capsules.iloc[-1]
    shape = sim.capsules[0].shape()
    for k in ("D", "theta", "r1", "r2", "r3"):
        assert shape[k] == row[k], k
    s = sim.capsules[0].stresslet()
    assert s["elastic"][0, 2] == row["sxz_elastic"]
    assert s["viscous"][0, 2] == row["sxz_viscous"]
    u = sim.fluid.velocity()
    assert u.shape == (32, 32, 32, 3)
    np.testing.assert_array_equal(
        u.astype(np.float32), capsflow.load(cli_run).fluid_field(120).velocity
    )
    assert not sim.capsules[0].nodes.flags.writeable
    with pytest.raises(ValueError, match="only 0 are left"):
        sim.step(1)


def test_checkpoint_resume_round_trip(cli_run, tmp_path):
    out = str(tmp_path / "ck")
    sim = capsflow.Simulation(QUICK, out=out, threads=1, **SHORT)
    sim.step(45)
    state = sim.capsules[0].nodes
    path = sim.checkpoint(str(tmp_path / "mid.bin"))
    assert os.path.exists(path)
    sim.step(20)  # past the checkpoint: the resume must cut the outputs back to step 45
    del sim
    sim = capsflow.Simulation.resume(path, out=out, threads=2)
    assert sim.step_count == 45
    np.testing.assert_array_equal(sim.capsules[0].nodes, state)
    sim.step(sim.total_steps - sim.step_count)
    same_outputs(cli_run, out)
    # and from the run folder's own checkpoints (written every 60 steps), by capsflow.resume
    ck = os.path.join(out, "checkpoints")
    assert sorted(os.listdir(ck))[-1] == "ckpt_000000000120.bin"


def test_a_finished_run_extended_by_resume(cli_run, tmp_path):
    """A finished 0.1 t* run taken on to 0.2 t* by resume(duration=) is the 0.2 t* run."""
    out = str(tmp_path / "extend")
    short = dict(SHORT, **{"run.duration": 0.1})
    capsflow.run(QUICK, out=out, threads=2, progress=False, **short)
    assert capsflow.load(out).summary["steps"] == 60
    with pytest.raises(ValueError, match="at most one"):
        capsflow.resume(out, steps=200, duration=0.3)
    with pytest.raises(capsflow.CapsflowError, match="cannot be shortened"):
        capsflow.resume(out, duration=0.05)
    run = capsflow.resume(out, threads=1, progress=False, duration=0.2)
    assert run.summary["steps"] == 120
    same_outputs(cli_run, out)


def test_stop_and_cli_resume(cli_run, tmp_path):
    """A simulation stopped early (as by Ctrl-C) continues with `capsflow resume`."""
    out = str(tmp_path / "stop")
    sim = capsflow.Simulation(QUICK, out=out, **SHORT)
    sim.step(70)
    ck = sim.stop()
    assert ck.endswith("ckpt_000000000070.bin")
    with pytest.raises(capsflow.CapsflowError, match="stopped after step 70"):
        sim._s.advance(1)
    subprocess.run([capsflow_command(), "resume", out, "--quiet"], check=True)
    same_outputs(cli_run, out)


def test_config_dict_and_overrides(cli_run, tmp_path):
    """A dict with the TOML's structure runs as the file does."""
    import tomllib

    with open(QUICK, "rb") as f:
        cfg = tomllib.load(f)
    cfg["run"].update(duration=0.2, output_every=0.05, vtk_every=0.1, checkpoint_every=0.1)
    run = capsflow.run(cfg, out=str(tmp_path / "dict"), progress=False)
    same_outputs(cli_run, run.dir)


def test_config_error_names_the_key(tmp_path):
    with pytest.raises(capsflow.ConfigError) as e:
        capsflow.run(QUICK, out=str(tmp_path / "bad"), progress=False, **{"domain.tau": 0.4})
    assert e.value.key == "domain.tau"
    assert "--set domain.tau" in str(e.value)
    with pytest.raises(capsflow.ConfigError) as e:
        capsflow.Simulation(QUICK, **{"capsule.bogus": 1})
    assert e.value.key == "capsule.bogus"
    with pytest.raises(capsflow.ConfigError) as e:
        capsflow.Simulation({"domain": {"size": [32, 32, 32]}, "run": {"steps": 10}, "bogus": {}})
    assert e.value.key == "bogus"
    # the placement check of the build names its key too
    with pytest.raises(capsflow.ConfigError) as e:
        capsflow.Simulation(QUICK, **{"capsule.centres": [[16.0, 16.0, 4.0]]})
    assert e.value.key == "capsule.centres"
    assert isinstance(e.value, ValueError)
    with pytest.raises(capsflow.ConfigError, match="cannot read config"):
        capsflow.run(str(tmp_path / "missing.toml"), out=str(tmp_path / "x"))
    with pytest.raises(TypeError):
        capsflow.run(42, out=str(tmp_path / "x"))


def test_instability_error_has_the_diagnostic(tmp_path):
    """A volume-error limit no capsule can keep stops the run at the first output step after
    step 0; the exception carries the diagnostic of `capsflow run`'s message."""
    out = tmp_path / "unstable"
    with pytest.raises(capsflow.InstabilityError) as e:
        capsflow.run(QUICK, out=str(out), progress=False, **SHORT, **{"stability.volume_error": 1e-12})
    err = e.value
    assert isinstance(err, capsflow.CapsflowError)
    assert err.step == 30 and err.time == pytest.approx(0.05) and err.time_unit == "t/t*"
    assert err.kind == "volume_error" and abs(err.value) > 1e-12
    assert err.quantity and err.limit and err.cause
    assert "capsule" in json.dumps(err.location)
    assert err.snapshot and os.path.exists(os.path.join(err.snapshot, "diagnostic.json"))
    with open(os.path.join(err.snapshot, "diagnostic.json")) as f:
        assert json.load(f)["instability"]["step"] == 30
    assert str(err).startswith("unstable at step 30")
    # the rows written so far stay, up to the failing output time
    assert list(capsflow.load(str(out)).capsules["step"]) == [0, 30]


def test_capsule_index_and_step_errors():
    sim = capsflow.Simulation(QUICK, **{"run.duration": 0.01})
    with pytest.raises(IndexError):
        sim.capsules[1]
    with pytest.raises(ValueError):
        sim.step(-1)
    assert len(sim.capsules) == 1
    d = sim.derived
    assert d["steps"] == 6
    sim.close()


def test_cli_errors_exit_1(tmp_path):
    r = subprocess.run(
        [capsflow_command(), "run", QUICK, "--out", str(tmp_path / "e"), "--set", "domain.tau=0.4"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 1
    assert "error: config key `domain.tau`" in r.stderr
    r = subprocess.run([capsflow_command(), "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("capsflow ")


def test_fluid_only_run_and_resume(tmp_path):
    """A configuration without capsules runs through capsflow.run as `capsflow run` does."""
    couette = os.path.join(os.path.dirname(QUICK), "couette.toml")
    ref = str(tmp_path / "cli")
    subprocess.run(
        [capsflow_command(), "run", couette, "--out", ref, "--quiet", "--set", "run.steps=60"],
        check=True,
    )
    run = capsflow.run(
        couette, out=str(tmp_path / "py"), progress=False, run__steps=60, run__checkpoint_every=30
    )
    assert run.capsules is None and list(run.fluid["step"])[-1] == 60
    assert filecmp.cmp(os.path.join(ref, "fluid.csv"), os.path.join(run.dir, "fluid.csv"), shallow=False)
    # finished: `capsflow resume` says so and changes nothing
    assert capsflow.resume(run.dir).dir == run.dir
    assert filecmp.cmp(os.path.join(ref, "fluid.csv"), os.path.join(run.dir, "fluid.csv"), shallow=False)
