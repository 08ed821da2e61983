"""Paper-style figures of a closed-loop trace, written to files.

The figures are ``matplotlib.figure.Figure`` objects made without pyplot
(`jaxvs._io_util.new_figure`): importing or calling this module never
changes the matplotlib backend, so a notebook's own ``plt.show()`` keeps
working next to it."""

from __future__ import annotations

import numpy as np

from ._io_util import atomic_savefig, new_figure
from .control import AXES
from .sim.metrics import REPORT_SCALE

__all__ = ["plot_surface_control_vdot", "plot_pose", "plot_errors", "finish_figure"]

_UNITS = ("cm", "cm", "cm", "deg", "deg")
_S_UNITS = ("cm/s", "cm/s", "cm/s", "deg/s", "deg/s")
_U_UNITS = ("m/s", "m/s", "m/s", "rad/s", "rad/s")


def finish_figure(fig, axes, path, title):
    """Grid, title, layout; write the PNG atomically and close the figure."""
    for ax in np.ravel(axes):
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    return path


def plot_surface_control_vdot(trace, dt: float, path, *, axes=("x", "A"), eps=None, title: str = ""):
    """Figs. 5-10 of the paper: S, control u and V-dot for the chosen axes."""
    idx = [AXES.index(a) for a in axes]
    t = np.arange(np.shape(trace.S)[0]) * dt
    fig, grid = new_figure(3, len(idx), figsize=(5 * len(idx), 7), sharex=True, squeeze=False)
    for col, i in enumerate(idx):
        grid[0, col].plot(t, np.asarray(trace.S)[:, i], lw=1)
        if eps is not None:
            for sgn in (-1, 1):
                grid[0, col].axhline(sgn * float(np.asarray(eps)[i]), color="gray", ls=":", lw=0.8)
        grid[0, col].set_ylabel(f"S [{_S_UNITS[i]}]")
        grid[0, col].set_title(f"{AXES[i]} {'direction' if i < 3 else 'orientation'}")
        grid[1, col].plot(t, np.asarray(trace.u)[:, i], lw=1, color="C1")
        grid[1, col].set_ylabel(f"u [{_U_UNITS[i]}]")
        grid[2, col].plot(t, np.asarray(trace.V_dot)[:, i], lw=1, color="C2")
        grid[2, col].set_ylabel("dV/dt")
        grid[2, col].set_xlabel("time [s]")
    return finish_figure(fig, grid, path, title)


def plot_pose(trace, dt: float, path, *, desired=None, title: str = ""):
    """Fig. 11: estimated and true relative pose on the 5 axes (cm, deg)."""
    t = np.arange(np.shape(trace.est_pose)[0]) * dt
    scale = REPORT_SCALE
    fig, grid = new_figure(5, 1, figsize=(8, 10), sharex=True)
    for i, ax in enumerate(grid):
        ax.plot(t, np.asarray(trace.true_relative)[:, i] * scale[i], lw=1, label="true")
        ax.plot(t, np.asarray(trace.est_pose)[:, i] * scale[i], lw=1, label="UKO+KF estimate", alpha=0.8)
        if desired is not None:
            ax.axhline(float(np.asarray(desired)[i]) * scale[i], color="k", ls="--", lw=0.8, label="desired")
        ax.set_ylabel(f"{AXES[i]} [{_UNITS[i]}]")
    grid[0].legend(loc="upper right", fontsize=8)
    grid[-1].set_xlabel("time [s]")
    return finish_figure(fig, grid, path, title)


def plot_errors(traces: dict, dt: float, path, *, title: str = ""):
    """True error per axis for several labelled traces (e.g. Table-1 vs tuned)."""
    fig, grid = new_figure(5, 1, figsize=(8, 10), sharex=True)
    for label, trace in traces.items():
        e = np.asarray(trace.e_true) * REPORT_SCALE
        t = np.arange(e.shape[0]) * dt
        for i, ax in enumerate(grid):
            ax.plot(t, e[:, i], lw=1, label=label)
    for i, ax in enumerate(grid):
        ax.set_ylabel(f"e_{AXES[i]} [{_UNITS[i]}]")
    grid[0].legend(fontsize=8)
    grid[-1].set_xlabel("time [s]")
    return finish_figure(fig, grid, path, title)
