"""Parameter sweeps from Python: :func:`sweep` (``capsflow sweep``) and :func:`load_sweep`."""

from __future__ import annotations

import json
import os
from typing import Any, Optional

from . import _native
from ._cli import command_path
from .errors import CapsflowError
from ._run import read_table

__all__ = ["sweep", "load_sweep"]


def sweep(
    file: str,
    out: str,
    jobs: int = 1,
    threads: Optional[int] = None,
    *,
    quiet: bool = True,
) -> Any:
    """Runs every point of the sweep ``file`` (a base configuration, ``[grid]`` lists,
    ``[set]`` values) into its own folder of ``out``, as ``capsflow sweep FILE --out OUT``
    does: finished points are skipped, interrupted ones resumed, each point runs as a
    ``capsflow run`` process (``jobs`` at once, ``threads`` each: default the cores divided
    by ``jobs``). Returns :func:`load_sweep` of ``out``. Raises :class:`CapsflowError` when
    points failed (their ``sweep.log`` says why), KeyboardInterrupt when interrupted."""
    if threads is None:
        threads = max(1, (os.cpu_count() or 1) // max(1, jobs))
    report = json.loads(
        _native.sweep(os.fspath(file), os.fspath(out), command_path(), jobs=jobs, threads=threads, quiet=quiet)
    )
    if report.get("signal") is not None:
        raise KeyboardInterrupt(
            f"sweep interrupted: call capsflow.sweep({os.fspath(file)!r}, {os.fspath(out)!r}) again to continue"
        )
    if report["failed"]:
        raise CapsflowError(
            f"{len(report['failed'])} of {report['points']} points failed: "
            f"{', '.join(report['failed'])} (see sweep.log in their folders)"
        )
    return load_sweep(out)


def load_sweep(dir: str) -> Any:
    """``DIR/summary.csv`` of a sweep (one row per finished point: the grid keys, D̄, θ, t_L,
    ω with errors, μ_r, …) as a pandas DataFrame, or a dict of NumPy arrays without pandas."""
    path = os.path.join(os.fspath(dir), "summary.csv")
    if not os.path.exists(path):
        raise CapsflowError(f"{dir}: no summary.csv (not a sweep folder, or not run yet)")
    return read_table(path)
