"""Shared fixtures: the quick capsule cut to 0.2 t* (120 steps, about a second on two cores),
run once by the ``capsflow`` command and once through :func:`capsflow.run`."""

import os
import shutil
import subprocess
import sys

import pytest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
QUICK = os.path.join(ROOT, "examples", "quick_capsule.toml")

# 0.2 t* = 120 steps; outputs every 30 steps, snapshots every 60, checkpoints every 60
SHORT = {
    "run.duration": 0.2,
    "run.output_every": 0.05,
    "run.vtk_every": 0.1,
    "run.checkpoint_every": 0.1,
}


def sets(overrides):
    """The overrides as the CLI's --set arguments."""
    from capsflow._config import override_list

    out = []
    for s in override_list(overrides):
        out += ["--set", s]
    return out


def capsflow_command():
    """The console command pip installed beside this interpreter."""
    exe = os.path.join(os.path.dirname(sys.executable), "capsflow")
    if not os.path.exists(exe):
        exe = shutil.which("capsflow")
    assert exe, "the capsflow command is not installed"
    return exe


@pytest.fixture(scope="session")
def cli_run(tmp_path_factory):
    """The short quick-capsule run made by `capsflow run` (the console command)."""
    out = tmp_path_factory.mktemp("cli") / "run"
    cmd = [capsflow_command(), "run", QUICK, "--out", str(out), "--quiet", "--threads", "2"]
    subprocess.run(cmd + sets(SHORT), check=True)
    return str(out)


@pytest.fixture(scope="session")
def py_run(tmp_path_factory):
    """The same run through capsflow.run()."""
    import capsflow

    out = tmp_path_factory.mktemp("py") / "run"
    return capsflow.run(QUICK, out=str(out), threads=1, progress=False, **SHORT)
