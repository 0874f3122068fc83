"""Sweeps from Python, and Ctrl-C (SIGINT) stopping a run with a checkpoint."""

import filecmp
import os
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest

import capsflow
from conftest import QUICK


def test_sweep_and_load_sweep(tmp_path):
    sweep_file = tmp_path / "sweep.toml"
    sweep_file.write_text(
        f'base = "{QUICK}"\n'
        '[grid]\n"capsule.capillary" = [0.1, 0.2]\n'
        '[set]\n"run.duration" = 0.1\n"run.output_every" = 0.02\n"run.vtk_every" = 0.0\n'
    )
    out = tmp_path / "sweep"
    table = capsflow.sweep(str(sweep_file), str(out), jobs=1, threads=1)
    assert isinstance(table, pd.DataFrame)
    assert len(table) == 2
    assert sorted(table["Ca"]) == [0.1, 0.2]
    assert {"D_bar", "theta", "mu_r"} <= set(table.columns)
    again = capsflow.load_sweep(str(out))
    pd.testing.assert_frame_equal(table, again)
    with pytest.raises(capsflow.CapsflowError, match="no summary.csv"):
        capsflow.load_sweep(str(tmp_path))


SCRIPT = """
import sys, capsflow
try:
    capsflow.run(sys.argv[1], out=sys.argv[2], progress=True, **{"run.duration": 1.0})
except KeyboardInterrupt as e:
    print("KeyboardInterrupt:", e, flush=True)
    sys.exit(3)
"""


def test_sigint_stops_with_a_checkpoint_and_resumes_bitwise(tmp_path):
    """SIGINT (what Ctrl-C and a notebook's interrupt send) stops capsflow.run after the current
    step with a checkpoint; capsflow.resume then finishes the run as if uninterrupted."""
    out = tmp_path / "interrupted"
    p = subprocess.Popen(
        [sys.executable, "-c", SCRIPT, QUICK, str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    csv = out / "capsules.csv"
    deadline = time.time() + 120
    while time.time() < deadline:
        if csv.exists() and len(csv.read_text().splitlines()) >= 4:  # header + steps 0, 30, 60
            break
        time.sleep(0.02)
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 3, stderr
    assert "interrupted after step" in stdout and "checkpoint written to" in stdout
    cks = os.listdir(out / "checkpoints")
    assert len(cks) == 1
    step = int(cks[0][5:17])
    assert 60 <= step < 600
    assert not (out / "summary.json").exists()
    run = capsflow.resume(str(out), progress=False)
    assert run.finished
    ref = capsflow.run(QUICK, out=str(tmp_path / "ref"), progress=False, **{"run.duration": 1.0})
    for name in ("capsules.csv", "suspension.csv", "fluid.csv", "fit.csv"):
        assert filecmp.cmp(out / name, os.path.join(ref.dir, name), shallow=False), name


class _LateInterrupt:
    """A native session whose third advance() returns and then meets a KeyboardInterrupt, as
    when SIGINT lands in the Python code of drive() between two chunks of steps."""

    def __init__(self, session):
        self._s = session
        self.calls = 0

    def __getattr__(self, name):
        return getattr(self._s, name)

    def advance(self, n, check_signals=True):
        out = self._s.advance(n, check_signals)
        self.calls += 1
        if self.calls == 3:
            raise KeyboardInterrupt
        return out


def test_an_interrupt_between_chunks_also_stops_with_a_checkpoint(tmp_path):
    """The Ctrl-C that lands outside advance() (drive()'s progress bar, its timing) stops the
    run with a checkpoint too, and says where, instead of leaving a run without one."""
    from capsflow import _native
    from capsflow._run import drive

    out = tmp_path / "late"
    session = _native.Session.start(
        str(out), config_path=QUICK, overrides=["run.duration=0.2", "run.vtk_every=0"]
    )
    late = _LateInterrupt(session)
    with pytest.raises(KeyboardInterrupt, match="interrupted after step") as e:
        drive(late, progress=False)
    assert "checkpoint written to" in str(e.value)
    assert session.stopped and not session.finished
    cks = os.listdir(out / "checkpoints")
    assert len(cks) == 1 and int(cks[0][5:17]) == session.step
    run = capsflow.resume(str(out), progress=False)
    assert run.finished
