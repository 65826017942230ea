"""Figures of learned 2-D dynamical systems: demonstrations, streamlines, reproductions (PNG).

matplotlib is imported here only, with the Agg backend: nothing needs a display.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dynamics.ds import velocity_grid  # noqa: E402
from dynamics.seds import SEDSParams, seds_velocity  # noqa: E402

__all__ = ["plot_seds_2d"]


def plot_seds_2d(params: SEDSParams, train, test, reproductions, path, title: str = "",
                 units: str = "mm", grid_points: int = 80) -> Path:
    """Draw a 2-D SEDS model over its demonstrations and write a PNG.

    Parameters
    ----------
    params : SEDSParams
        A 2-D model.
    train, test : sequence of ndarray, each (n_steps, 2)
        Training and held-out demonstrations (``units``).
    reproductions : sequence of ndarray, each (n_steps, 2)
        Integrated trajectories of the model.
    path : str or Path
        Output PNG.
    """
    everything = np.vstack([*train, *test, *reproductions])
    lower, upper = everything.min(axis=0), everything.max(axis=0)
    pad = 0.1 * (upper - lower)
    axes, velocity = velocity_grid(partial(seds_velocity, params), lower - pad, upper + pad,
                                   grid_points)
    fig, ax = plt.subplots(figsize=(6.4, 5.6), dpi=120)
    speed = np.linalg.norm(velocity, axis=2).T
    ax.streamplot(axes[0], axes[1], velocity[..., 0].T, velocity[..., 1].T, color=speed,
                  cmap="Greys", density=1.4, linewidth=0.7, arrowsize=0.7)
    for i, demo in enumerate(train):
        ax.plot(demo[:, 0], demo[:, 1], color="tab:blue", lw=2, alpha=0.8,
                label="training demonstrations" if i == 0 else None)
    for i, demo in enumerate(test):
        ax.plot(demo[:, 0], demo[:, 1], color="tab:green", lw=2, alpha=0.8, ls="--",
                label="test demonstrations" if i == 0 else None)
    for i, run in enumerate(reproductions):
        ax.plot(run[:, 0], run[:, 1], color="tab:red", lw=1.3,
                label="reproductions" if i == 0 else None)
        ax.plot(*run[0], "o", color="tab:red", ms=4)
    ax.scatter(params.means[:, 0] + params.attractor[0], params.means[:, 1] + params.attractor[1],
               marker="+", color="tab:purple", s=60, label="gating means", zorder=5)
    ax.plot(*params.attractor, "k*", ms=14, label="attractor")
    ax.set_xlabel(f"x ({units})")
    ax.set_ylabel(f"y ({units})")
    ax.set_title(title)
    ax.set_aspect("equal")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
