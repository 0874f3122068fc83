"""Running a configuration and loading a run folder: :func:`run`, :func:`resume`,
:func:`load` and :class:`Run`."""

from __future__ import annotations

import csv
import glob
import json
import os
import re
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

import numpy as np

from . import _native
from ._config import ConfigLike, config_args, override_dict
from .errors import CapsflowError

__all__ = ["Run", "Membranes", "FluidField", "run", "resume", "load", "read_table"]


def _pandas():
    try:
        import pandas

        return pandas
    except ImportError:
        return None


def read_table(path: str) -> Any:
    """A CSV output of capsflow as a pandas DataFrame when pandas is installed, else a dict
    of NumPy arrays (one float array per column; text columns as arrays of str)."""
    pd = _pandas()
    if pd is not None:
        return pd.read_csv(path)
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return {}
    header, body = rows[0], rows[1:]
    out: Dict[str, np.ndarray] = {}
    for k, name in enumerate(header):
        col = [r[k] if k < len(r) else "" for r in body]
        try:
            out[name] = np.array([float(v) if v != "" else np.nan for v in col])
        except ValueError:
            out[name] = np.array(col)
    return out


@dataclass
class Membranes:
    """The membranes of one snapshot (``vtk/membranes_STEP.vtp``), as NumPy arrays.

    ``nodes`` (N, 3) positions; ``faces`` (F, 3) node indices into ``nodes``; ``capsule`` (N,)
    the capsule of each node; ``fields`` the face fields by name, (F,) each: ``I1``, ``I2``,
    ``area_ratio``, ``energy_density`` and of the tensions ``elastic_tension`` and
    ``viscous_tension`` the mean tension (half the trace); ``step`` and ``path`` the
    snapshot's."""

    step: int
    path: str
    nodes: np.ndarray
    faces: np.ndarray
    capsule: Optional[np.ndarray]
    fields: Dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class FluidField:
    """The fluid of one snapshot (``vtk/fluid_STEP.vti``): ``density`` (Nx, Ny, Nz) and
    ``velocity`` (Nx, Ny, Nz, 3), indexed ``[x, y, z]`` (lattice units)."""

    step: int
    path: str
    density: np.ndarray
    velocity: np.ndarray


def read_membranes(path: str, step: int = -1) -> Membranes:
    """Reads a membrane snapshot (``.vtp``) with capsflow's own reader."""
    pts, tris, cap, fields = _native.read_vtp(os.fspath(path))
    nodes = np.frombuffer(pts, dtype="<f8").reshape(-1, 3)
    faces = np.frombuffer(tris, dtype="<u4").reshape(-1, 3).astype(np.int64)
    capsule = None if cap is None else np.frombuffer(cap, dtype="<i8")
    return Membranes(
        step=step,
        path=os.fspath(path),
        nodes=nodes,
        faces=faces,
        capsule=capsule,
        fields={name: np.frombuffer(b, dtype="<f8") for name, b in fields},
    )


_VTK_TYPES = {
    "Float64": "<f8",
    "Float32": "<f4",
    "Int64": "<i8",
    "UInt64": "<u8",
    "Int32": "<i4",
    "UInt32": "<u4",
}


def read_vti(path: str, step: int = -1) -> FluidField:
    """Reads a fluid snapshot (``.vti``) as capsflow writes it: appended raw little-endian
    arrays with UInt64 block headers, x fastest."""
    with open(path, "rb") as f:
        data = f.read()
    marker = data.find(b'<AppendedData encoding="raw">')
    if marker < 0:
        raise CapsflowError(f"{path}: not a capsflow .vti (no raw appended data)")
    start = data.index(b"_", marker) + 1
    head = data[:marker].decode("utf-8") + "</VTKFile>"
    root = ET.fromstring(head)
    image = root.find("ImageData")
    if image is None:
        raise CapsflowError(f"{path}: no ImageData")
    ext = [int(v) for v in image.attrib["WholeExtent"].split()]
    nx, ny, nz = ext[1] - ext[0] + 1, ext[3] - ext[2] + 1, ext[5] - ext[4] + 1
    arrays = {}
    for a in root.iter("DataArray"):
        dtype = np.dtype(_VTK_TYPES[a.attrib["type"]])
        comps = int(a.attrib.get("NumberOfComponents", "1"))
        off = start + int(a.attrib["offset"])
        nbytes = int(np.frombuffer(data, dtype="<u8", count=1, offset=off)[0])
        values = np.frombuffer(data, dtype=dtype, count=nbytes // dtype.itemsize, offset=off + 8)
        # file order: x fastest, then y, then z -> index [z, y, x], transposed to [x, y, z]
        shaped = values.reshape(nz, ny, nx, comps) if comps > 1 else values.reshape(nz, ny, nx)
        arrays[a.attrib["Name"]] = np.ascontiguousarray(
            shaped.transpose((2, 1, 0, 3) if comps > 1 else (2, 1, 0))
        )
    if "density" not in arrays or "velocity" not in arrays:
        raise CapsflowError(f"{path}: no density and velocity arrays")
    return FluidField(step=step, path=os.fspath(path), density=arrays["density"], velocity=arrays["velocity"])


def _snapshots(dir: str, stem: str, ext: str) -> Dict[int, str]:
    found = {}
    for p in glob.glob(os.path.join(dir, "vtk", f"{stem}_*.{ext}")):
        m = re.fullmatch(rf"{stem}_(\d+)\.{ext}", os.path.basename(p))
        if m:
            found[int(m.group(1))] = p
    return found


def _pick(found: Dict[int, str], step: Optional[int], what: str, dir: str) -> int:
    if not found:
        raise CapsflowError(f"{dir}: no {what} snapshots in vtk/ (run.vtk_every = 0?)")
    if step is None:
        return max(found)
    if step not in found:
        raise CapsflowError(
            f"{dir}: no {what} snapshot at step {step}; there are {sorted(found)}"
        )
    return step


class Run:
    """A run folder (what ``capsflow run`` writes), loaded.

    ``summary`` is ``summary.json`` (an empty dict while the run is unfinished); ``capsules``,
    ``suspension``, ``fluid`` and ``fit`` are the CSV files as DataFrames (pandas) or dicts of
    NumPy arrays (without pandas), None where the file is missing (``fit`` before the run's
    end; ``capsules`` and ``suspension`` in a fluid-only run). The VTK snapshots are read on
    demand: :meth:`membranes` and :meth:`fluid_field`."""

    def __init__(self, dir: str) -> None:
        self.dir = os.fspath(dir)
        if not os.path.isdir(self.dir):
            raise CapsflowError(f"{self.dir}: no such run folder")
        if not os.path.exists(os.path.join(self.dir, "fluid.csv")):
            raise CapsflowError(f"{self.dir}: not a capsflow run folder (no fluid.csv)")
        self.reload()

    def reload(self) -> "Run":
        """Reads the folder's files again (after more steps of a running simulation)."""
        path = os.path.join(self.dir, "summary.json")
        self.summary: Dict[str, Any] = {}
        if os.path.exists(path):
            with open(path) as f:
                self.summary = json.load(f)
        self.capsules = self._table("capsules.csv")
        self.suspension = self._table("suspension.csv")
        self.fluid = self._table("fluid.csv")
        self.fit = self._table("fit.csv")
        return self

    def _table(self, name: str) -> Any:
        path = os.path.join(self.dir, name)
        return read_table(path) if os.path.exists(path) else None

    @property
    def finished(self) -> bool:
        """Whether the run ran to its end (``summary.json`` is written then)."""
        return bool(self.summary)

    def membrane_steps(self) -> List[int]:
        """The steps of the membrane snapshots, in order."""
        return sorted(_snapshots(self.dir, "membranes", "vtp"))

    def fluid_steps(self) -> List[int]:
        """The steps of the fluid snapshots, in order."""
        return sorted(_snapshots(self.dir, "fluid", "vti"))

    def membranes(self, step: Optional[int] = None) -> Membranes:
        """The membranes of the snapshot at ``step`` (default: the newest), from the run's own
        ``.vtp``: nodes, faces, capsule ids and face fields as NumPy arrays."""
        found = _snapshots(self.dir, "membranes", "vtp")
        s = _pick(found, step, "membrane", self.dir)
        return read_membranes(found[s], s)

    def fluid_field(self, step: Optional[int] = None) -> FluidField:
        """Density (Nx, Ny, Nz) and velocity (Nx, Ny, Nz, 3) of the fluid snapshot at
        ``step`` (default: the newest), from the run's ``.vti``."""
        found = _snapshots(self.dir, "fluid", "vti")
        s = _pick(found, step, "fluid", self.dir)
        return read_vti(found[s], s)

    def plot_fit(self, ax: Any = None, capsule: Optional[int] = None) -> Any:
        """Plots D(t/t*) with the fit D̄[1 − exp(−t/t_L) cos(ω t)] (needs matplotlib): the
        capsule average (or one ``capsule``) as hollow markers, the fit as a line, D̄, t_L and ω
        in the legend. Returns the matplotlib Axes."""
        from .plotting import plot_fit

        return plot_fit(self, ax=ax, capsule=capsule)

    def __repr__(self) -> str:
        state = "finished" if self.finished else "unfinished"
        return f"capsflow.Run({self.dir!r}, {state})"


def load(dir: str) -> Run:
    """Loads the run folder ``dir`` (what ``capsflow run`` or :func:`run` wrote)."""
    return Run(dir)


class _Progress:
    """A tqdm progress bar (``tqdm.auto``: a widget in a notebook) when tqdm is installed and
    ``show``; else nothing."""

    def __init__(self, total: int, initial: int, show: bool, desc: str) -> None:
        self.bar = None
        if show:
            try:
                from tqdm.auto import tqdm

                self.bar = tqdm(total=total, initial=initial, unit="step", desc=desc)
            except ImportError:
                self.bar = None

    def update(self, n: int, message: str) -> None:
        if self.bar is not None:
            self.bar.update(n)
            if message:
                self.bar.set_postfix_str(message, refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def drive(session: Any, progress: bool = True, desc: str = "capsflow") -> Optional[dict]:
    """Steps a native session to its end in chunks of about a fifth of a second, updating
    the progress bar between chunks; Ctrl-C stops it after the current step with a
    checkpoint (KeyboardInterrupt then says where). Returns None, or the stop's
    {"step", "signal", "checkpoint"}."""
    bar = _Progress(session.total_steps, session.step, progress, desc)
    chunk = 1
    try:
        while not session.finished:
            n = min(chunk, session.total_steps - session.step)
            t0 = time.perf_counter()
            stopped = session.advance(n)
            dt = time.perf_counter() - t0
            bar.update(n, session.message)
            if stopped is not None:
                return stopped
            # aim at 0.2 s per chunk, growing at most 4x at a time
            rate = n / max(dt, 1e-6)
            chunk = max(1, min(int(0.2 * rate), 4 * chunk))
    except KeyboardInterrupt:
        # advance() turns a Ctrl-C during its steps into a stop with a checkpoint; one that
        # lands in this loop's own Python code, between two chunks, stops the run the same way.
        if session.stopped or session.finished:
            raise
        stopped = session.stop()
        raise KeyboardInterrupt(
            f"interrupted after step {stopped['step']}: checkpoint written to "
            f"{stopped['checkpoint']}; continue with capsflow.Simulation.resume({session.dir!r}) "
            f"or `capsflow resume {session.dir}`"
        ) from None
    finally:
        bar.close()
    return None


def run(
    config: ConfigLike,
    out: str,
    threads: Optional[int] = None,
    *,
    quiet: bool = True,
    progress: bool = True,
    **overrides: Any,
) -> Run:
    """Runs a configuration into the folder ``out``, as ``capsflow run CONFIG --out OUT
    --set KEY=VALUE ...`` does (the same outputs, bitwise), and returns the loaded :class:`Run`.

    ``config`` is a TOML file or a dict with the TOML's structure
    (``{"domain": {"size": [32, 32, 32]}, ...}``); ``overrides`` are the dotted ``--set`` keys,
    given as ``**{"run.duration": 0.2}`` or ``run__duration=0.2``. ``threads`` (default: all
    cores) does not change the results. ``progress`` shows a tqdm bar (in a notebook, a
    widget); ``quiet=False`` also prints the CLI's plan and progress lines on stderr.
    Ctrl-C stops the run after the current step with a checkpoint (continue with
    :func:`resume`) and raises KeyboardInterrupt. Raises :class:`ConfigError` for a bad
    configuration and :class:`InstabilityError` when the run goes unstable."""
    path, js, sets = config_args(config, override_dict(overrides))
    out = os.fspath(out)
    if not _native.has_capsules(config_path=path, config_json=js, overrides=sets):
        _native.run_fluid(out, config_path=path, config_json=js, overrides=sets, threads=threads, quiet=quiet)
        return Run(out)
    session = _native.Session.start(
        out, config_path=path, config_json=js, overrides=sets, threads=threads, quiet=quiet
    )
    drive(session, progress=progress)
    return Run(out)


def resume(
    dir: str,
    threads: Optional[int] = None,
    *,
    quiet: bool = True,
    progress: bool = True,
    steps: Optional[int] = None,
    duration: Optional[float] = None,
) -> Run:
    """Continues the run in ``dir`` from its newest valid checkpoint to its end, as ``capsflow
    resume DIR`` does (bitwise the result of an uninterrupted run); returns the :class:`Run`.
    With ``steps`` or ``duration`` (in t*) the run goes on to that end instead of its own,
    also after it finished, as ``capsflow resume DIR --steps N / --duration T`` does."""
    dir = os.fspath(dir)
    if steps is not None and duration is not None:
        raise ValueError("give at most one of steps and duration")
    extend = steps is not None or duration is not None
    if not extend and os.path.exists(os.path.join(dir, "summary.json")):
        # written only at a run's end: finished, nothing to continue (as `capsflow resume`)
        return Run(dir)
    if not os.path.exists(os.path.join(dir, "capsules.csv")):
        # a fluid-only run: the command line's resume, in this process
        args = ["capsflow", "resume", dir] + (["--quiet"] if quiet else [])
        if steps is not None:
            args += ["--steps", str(steps)]
        if duration is not None:
            args += ["--duration", repr(float(duration))]
        _native.cli_main(args)
        return Run(dir)
    session = _native.Session.resume(
        dir, threads=threads, quiet=quiet, steps=steps, duration=duration
    )
    drive(session, progress=progress)
    return Run(dir)
