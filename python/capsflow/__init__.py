"""capsflow: deformable, viscoelastic capsules in shear flow with the immersed-boundary
lattice-Boltzmann method, from Python.

Run and analyse::

    import capsflow
    run = capsflow.run("examples/quick_capsule.toml", out="out/quick", **{"run.duration": 2.0})
    run.summary["D_bar"], run.capsules.head()     # summary.json, capsules.csv (pandas)
    run.plot_fit()                                 # D(t/t*) with its fit (matplotlib)
    m = run.membranes()                            # nodes, faces, face fields (NumPy)

Step from a script (ESPResSo style)::

    sim = capsflow.Simulation("examples/quick_capsule.toml", out="out/steps")
    sim.step(100)
    sim.time, sim.capsules[0].shape()["D"], sim.fluid.velocity().shape

The results are bitwise those of the ``capsflow`` command line with the same configuration
(``pip install`` puts that command on the PATH too). Physics, units and outputs:
the project's README.md and docs/design.md.
"""

from . import _native
from .errors import CapsflowError, ConfigError, InstabilityError
from .plotting import plot_membranes
from ._run import FluidField, Membranes, Run, load, read_table, resume, run
from .simulation import Capsule, Fluid, Simulation
from .sweep import load_sweep, sweep

__version__ = _native.__version__

__all__ = [
    "CapsflowError",
    "ConfigError",
    "InstabilityError",
    "Run",
    "Membranes",
    "FluidField",
    "Simulation",
    "Capsule",
    "Fluid",
    "run",
    "resume",
    "load",
    "read_table",
    "sweep",
    "load_sweep",
    "plot_membranes",
]
