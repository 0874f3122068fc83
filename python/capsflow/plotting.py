"""Plots of a run with matplotlib (optional): :func:`plot_fit` and :func:`plot_membranes`."""

from __future__ import annotations

from typing import Any, Optional

import numpy as np

__all__ = ["plot_fit", "plot_membranes"]


def _column(table: Any, name: str) -> np.ndarray:
    return np.asarray(table[name], dtype=float)


def plot_fit(run: Any, ax: Any = None, capsule: Optional[int] = None) -> Any:
    """D(t/t*) of ``run`` (the capsule average, or one ``capsule``) as hollow markers with
    its fit D̄[1 − exp(−t/t_L) cos(ω t)] as a line (the paper's Fig. 2, as ``fit.png``);
    returns the Axes."""
    import matplotlib.pyplot as plt

    if run.capsules is None:
        raise ValueError(f"{run.dir}: no capsules.csv (a fluid-only run has no D(t))")
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4))
    t = _column(run.capsules, "time")
    cap = _column(run.capsules, "capsule")
    d = _column(run.capsules, "D")
    if capsule is None:
        times = np.unique(t)
        mean = np.array([d[t == x].mean() for x in times])
        label = "⟨D⟩ (capsule average)" if len(np.unique(cap)) > 1 else "D"
    else:
        sel = cap == capsule
        times, mean = t[sel], d[sel]
        label = f"D of capsule {capsule}"
    ax.plot(times, mean, "o", mfc="none", ms=4, label=label)
    params = _fit_params(run, capsule)
    if params is not None:
        dbar, tl, om = params
        x = np.linspace(0.0, times.max() if len(times) else 1.0, 400)
        y = dbar * (1.0 - np.exp(-x / tl) * np.cos(om * x))
        doubt = "" if capsule is not None or run.summary.get("converged", True) else " (not converged)"
        ax.plot(x, y, "-", label=f"fit: D̄ = {dbar:.4f}, t_L = {tl:.3f}, ω = {om:.3f}{doubt}")
    ax.set_xlabel("t / t*")
    ax.set_ylabel("D")
    ax.legend(loc="lower right", fontsize=8)
    return ax


def _fit_params(run: Any, capsule: Optional[int]):
    """(D̄, t_L, ω) of the fit: the row of ``fit.csv`` for ``capsule`` (−1: the capsule
    average), falling back to ``summary.json``; None where there is no finite fit."""
    table = run.fit
    want = -1 if capsule is None else capsule
    if table is not None and "D_bar" in table:
        caps = _column(table, "capsule")
        rows = np.flatnonzero(caps == want)
        if len(rows):
            k = rows[0]
            vals = tuple(float(_column(table, c)[k]) for c in ("D_bar", "t_L", "omega"))
            if all(np.isfinite(vals)):
                return vals
    if capsule is not None:
        return None
    s = run.summary or {}
    try:
        vals = (float(s["D_bar"]), float(s["t_L"]), float(s["omega"]))
    except (KeyError, TypeError, ValueError):
        return None
    return vals if all(np.isfinite(vals)) else None


def plot_membranes(membranes: Any, ax: Any = None, field: Optional[str] = None) -> Any:
    """Renders a :class:`~capsflow.Membranes` snapshot in 3-D (matplotlib's ``plot_trisurf``),
    coloured by a face field (``energy_density``, …) or uniformly; returns the Axes."""
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    if ax is None:
        fig = plt.figure(figsize=(5, 5))
        ax = fig.add_subplot(projection="3d")
    tris = membranes.nodes[membranes.faces]
    coll = Poly3DCollection(tris, linewidths=0.1, edgecolors="k", alpha=0.9)
    if field is not None:
        values = membranes.fields[field]
        coll.set_array(values)
        coll.set_cmap("viridis")
        plt.colorbar(coll, ax=ax, shrink=0.6, label=field)
    else:
        coll.set_facecolor("tab:red")
    ax.add_collection3d(coll)
    lo, hi = membranes.nodes.min(axis=0), membranes.nodes.max(axis=0)
    c, r = 0.5 * (lo + hi), 0.5 * (hi - lo).max()
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    return ax
