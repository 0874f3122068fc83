"""The stepping API, in the manner of ESPResSo's ``system.integrator.run(n)``::

    sim = capsflow.Simulation("examples/quick_capsule.toml", out="out/py")
    sim.step(100)
    sim.time, sim.capsules[0].shape()["D"], sim.fluid.velocity().shape

A :class:`Simulation` is ``capsflow run`` cut into pieces: the same stepper and loop, writing
the same outputs into its folder, so that its state and files are bitwise those of
``capsflow run`` with the same configuration however the steps are split.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from typing import Any, Dict, Iterator, Optional

import numpy as np

from . import _native
from ._config import ConfigLike, config_args, override_dict
from ._run import Run, drive

__all__ = ["Simulation", "Capsule", "Fluid"]


def _sym(v: Any) -> np.ndarray:
    """[xx, yy, zz, xy, xz, yz] as a symmetric 3×3 array."""
    xx, yy, zz, xy, xz, yz = v
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


class Capsule:
    """Capsule ``index`` of a :class:`Simulation`, read at the simulation's current step.
    Arrays are read-only copies of the state (they do not change as the simulation steps)."""

    def __init__(self, sim: "Simulation", index: int) -> None:
        self._sim = sim
        self.index = index

    @property
    def nodes(self) -> np.ndarray:
        """Node positions, (N, 3), lattice units."""
        b = self._sim._s.nodes(self.index)
        return _frozen(np.frombuffer(b, dtype="<f8").reshape(-1, 3).copy())

    @property
    def faces(self) -> np.ndarray:
        """Triangles, (F, 3), indices into :attr:`nodes`."""
        b = self._sim._s.faces(self.index)
        return _frozen(np.frombuffer(b, dtype="<u4").reshape(-1, 3).astype(np.int64))

    @property
    def velocities(self) -> np.ndarray:
        """Node velocities of the last step, (N, 3)."""
        b = self._sim._s.velocities(self.index)
        return _frozen(np.frombuffer(b, dtype="<f8").reshape(-1, 3).copy())

    @property
    def forces(self) -> np.ndarray:
        """Total node forces of the last step (what was spread to the fluid), (N, 3)."""
        b = self._sim._s.forces(self.index)
        return _frozen(np.frombuffer(b, dtype="<f8").reshape(-1, 3).copy())

    def shape(self) -> Dict[str, Any]:
        """The shape as ``capsules.csv`` reports it: ``D`` (Taylor deformation), ``theta``
        (inclination, radians), ``r1`` ≥ ``r2`` ≥ ``r3`` (semi-axes of the inertia ellipsoid),
        ``centroid``, ``volume``, ``area``."""
        d = dict(self._sim._s.shape(self.index))
        d["centroid"] = np.array(d["centroid"])
        return d

    def stresslet(self) -> Dict[str, np.ndarray]:
        """The stresslets about the centroid from the last step's forces (lattice units), as
        3×3 arrays: ``elastic``, ``viscous`` and ``contact`` (``sxz_elastic`` etc. of
        ``capsules.csv`` are their xz components)."""
        return {k: _sym(v) for k, v in self._sim._s.stresslet(self.index).items()}

    def __repr__(self) -> str:
        return f"capsflow.Capsule({self.index}, step {self._sim.step_count})"


class _Capsules:
    """The capsules of a simulation, as a sequence of :class:`Capsule`."""

    def __init__(self, sim: "Simulation") -> None:
        self._sim = sim

    def __len__(self) -> int:
        return self._sim._s.capsule_count

    def __getitem__(self, i: int) -> Capsule:
        n = len(self)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"capsule {i} does not exist: the simulation has {n}")
        return Capsule(self._sim, i)

    def __iter__(self) -> Iterator[Capsule]:
        return (Capsule(self._sim, i) for i in range(len(self)))


class Fluid:
    """The fluid of a :class:`Simulation` at its current step (copies, indexed ``[x, y, z]``)."""

    def __init__(self, sim: "Simulation") -> None:
        self._sim = sim

    def _fields(self):
        rho, u = self._sim._s.fluid_fields()
        nx, ny, nz = self._sim._s.size
        rho = np.frombuffer(rho, dtype="<f8").reshape(nz, ny, nx).transpose(2, 1, 0)
        u = np.frombuffer(u, dtype="<f8").reshape(nz, ny, nx, 3).transpose(2, 1, 0, 3)
        return np.ascontiguousarray(rho), np.ascontiguousarray(u)

    def velocity(self) -> np.ndarray:
        """Velocity of every lattice node, (Nx, Ny, Nz, 3), lattice units."""
        return _frozen(self._fields()[1])

    def density(self) -> np.ndarray:
        """Density of every lattice node, (Nx, Ny, Nz)."""
        return _frozen(self._fields()[0])

    @property
    def size(self):
        """The lattice size (Nx, Ny, Nz)."""
        return tuple(self._sim._s.size)


class Simulation:
    """A run with capsules that a script advances: ``sim.step(n)``.

    ``config`` is a TOML file or a dict with the TOML's structure, ``overrides`` the dotted
    ``--set`` keys (``**{"run.duration": 1.0}`` or ``run__duration=1.0``). The outputs of
    ``capsflow run`` (CSV rows at every output step, VTK snapshots, scheduled checkpoints, at
    the end ``summary.json`` and the fit) go into ``out``; without it into a temporary folder
    removed when the simulation is closed or collected. The run's length (``run.duration``
    or ``run.steps``) bounds the steps. Construction runs step 0 (the initial state and its
    output rows)."""

    def __init__(
        self,
        config: ConfigLike,
        out: Optional[str] = None,
        threads: Optional[int] = None,
        *,
        quiet: bool = True,
        **overrides: Any,
    ) -> None:
        path, js, sets = config_args(config, override_dict(overrides))
        self._tmp = None
        if out is None:
            self._tmp = tempfile.mkdtemp(prefix="capsflow-")
            out = self._tmp
        self._s = _native.Session.start(
            os.fspath(out),
            config_path=path,
            config_json=js,
            overrides=sets,
            threads=threads,
            quiet=quiet,
        )
        self._init()

    def _init(self) -> None:
        self.capsules = _Capsules(self)
        self.fluid = Fluid(self)

    @classmethod
    def resume(
        cls,
        path: str,
        out: Optional[str] = None,
        threads: Optional[int] = None,
        *,
        quiet: bool = True,
    ) -> "Simulation":
        """Continues a run from a checkpoint: ``path`` is a run folder (its newest valid
        checkpoint) or a checkpoint file (``DIR/checkpoints/ckpt_*.bin``, or one written by
        :meth:`checkpoint` anywhere: then ``out`` names the run folder whose outputs it
        continues). The outputs are cut back to the checkpoint's step and continued, so the
        result is bitwise that of an uninterrupted run."""
        path = os.fspath(path)
        if os.path.isdir(path):
            dir, ck = path, None
        else:
            ck = path
            if out is None:
                parent = os.path.dirname(os.path.abspath(path))
                if os.path.basename(parent) != "checkpoints":
                    raise ValueError(
                        "give out= (the run folder whose outputs the checkpoint continues) "
                        "for a checkpoint outside a run's checkpoints/ folder"
                    )
                out = os.path.dirname(parent)
            dir = out
        self = cls.__new__(cls)
        self._tmp = None
        self._s = _native.Session.resume(os.fspath(dir), checkpoint=ck, threads=threads, quiet=quiet)
        self._init()
        return self

    def step(self, n: int = 1) -> None:
        """Advances ``n`` steps, writing the outputs that fall in them. Ctrl-C stops after the
        current step with a checkpoint and raises KeyboardInterrupt; more steps than are left
        of the configured run is a ValueError that changes nothing. After the last step
        ``summary.json`` and the fit are written."""
        if n < 0:
            raise ValueError("n must be >= 0")
        left = self.total_steps - self.step_count
        if n > left:
            raise ValueError(
                f"{n} steps asked for, but only {left} are left of the configured run "
                f"({self.total_steps} steps; raise run.duration or run.steps)"
            )
        self._s.advance(int(n))

    def run(self, progress: bool = True) -> Run:
        """Advances to the end of the configured run (with a progress bar) and returns the
        loaded :class:`Run` of its folder."""
        drive(self._s, progress=progress)
        return Run(self.out)

    def checkpoint(self, path: Optional[str] = None) -> str:
        """Writes the current state as a checkpoint: into the run's ``checkpoints/`` (default)
        or to the file ``path``; returns its path. For :meth:`resume` or ``capsflow resume``."""
        return self._s.checkpoint(None if path is None else os.fspath(path))

    def stop(self) -> str:
        """Stops the run here with a checkpoint in ``checkpoints/`` (as SIGINT would); returns
        the checkpoint's path. The simulation cannot step further; resume it."""
        return self._s.stop()["checkpoint"]

    @property
    def step_count(self) -> int:
        """The last step done (0 after construction)."""
        return self._s.step

    @property
    def time(self) -> float:
        """t/t* after the last step done (the ``time`` column of the outputs)."""
        return self._s.time

    @property
    def total_steps(self) -> int:
        """Steps of the configured run."""
        return self._s.total_steps

    @property
    def finished(self) -> bool:
        """Whether every step of the configured run is done."""
        return self._s.finished

    @property
    def out(self) -> str:
        """The folder the outputs go to."""
        return self._s.dir

    @property
    def derived(self) -> Dict[str, Any]:
        """The derived lattice values (``[derived]`` of ``config.resolved.toml``)."""
        import json

        return json.loads(self._s.derived_json())

    def load(self) -> Run:
        """The outputs written so far, as a :class:`Run`."""
        return Run(self.out)

    def close(self) -> None:
        """Removes the temporary output folder (when no ``out`` was given)."""
        if getattr(self, "_tmp", None):
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def __enter__(self) -> "Simulation":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    def __repr__(self) -> str:
        return (
            f"capsflow.Simulation(step {self.step_count}/{self.total_steps}, "
            f"t/t* = {self.time:.4f}, out={self.out!r})"
        )
