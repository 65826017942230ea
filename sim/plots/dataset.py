"""Dataset figures as PNG files (matplotlib, Agg backend, imported here only).

- ``demonstrations.png``: as the paper's Fig. 3(a), the leader's and the follower's wrists in
  the proximity-height plane. Proximity is the horizontal distance (m) from the wrist to the
  dataset's handover point (:func:`handover_point`: where the wrists meet, from the data
  alone; a trained model's handover point, the leader's attractor that the paper's Psi is
  taken about, is the leader's wrist there, a few centimetres short of it); height is z (m).
  Handover and place trials in distinct colours.
- ``speed_profiles.png``: wrist speed (m/s) against time since the leader's motion onset.
- ``top_view.png``: the same trials seen from above (x, y), with both partners' sides.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.data.recordings import Dataset, frame_aligned
from sim.data.stats import segment_wrist, speed

__all__ = ["LABEL_COLOURS", "handover_point", "plot_dataset", "top_view_ylabel"]

LABEL_COLOURS = {"handover": "#1f77b4", "place": "#d95f02"}


def top_view_ylabel(dataset: Dataset) -> str:
    """The top view's y label: the leader-to-follower direction, or, for a dataset whose
    frame is not aligned (``import motive --no-align``), the source's own axis."""
    if frame_aligned(dataset.metadata):
        return "y (m): leader toward follower"
    return "y (m): the source's axis (frame not aligned)"


def handover_point(dataset: Dataset) -> np.ndarray:
    """Where the object changes hands (m), ``(3,)``.

    The mean, over handover trials with a follower, of the midpoint between the two wrists at
    their closest approach (robust to recordings that go on after the exchange, as KTH's
    imported with ``--whole`` do); without such trials, the mean leader end point of the
    handover trials (of all trials if there is none), the paper's attractor.
    """
    handovers = dataset.with_label("handover")
    meetings = []
    for trial in handovers:
        if trial.follower is None:
            continue
        gap = np.linalg.norm(trial.leader - trial.follower, axis=1)
        if np.isnan(gap).all():
            continue
        closest = int(np.nanargmin(gap))
        meetings.append((trial.leader[closest] + trial.follower[closest]) / 2.0)
    if meetings:
        return np.mean(meetings, axis=0)
    return np.mean([segment_wrist(trial)[0].end_point
                    for trial in handovers or dataset.trials], axis=0)


def _proximity(positions: np.ndarray, point: np.ndarray) -> np.ndarray:
    return np.linalg.norm(positions[:, :2] - point[None, :2], axis=1)


def plot_dataset(dataset: Dataset, out: Path | str, dpi: int = 120) -> list[Path]:
    """Write the dataset figures into ``out`` (created if needed).

    Parameters
    ----------
    dataset : Dataset
    out : path-like
        Output folder.
    dpi : int
        Resolution of the PNG files.

    Returns
    -------
    list of Path
        The files written.
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt
    from matplotlib.lines import Line2D

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    point = handover_point(dataset)
    legend = [Line2D([], [], color=colour, label=label) for label, colour in
              LABEL_COLOURS.items() if dataset.with_label(label)]
    written = []

    figure, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True, constrained_layout=True)
    for trial in dataset.trials:
        colour = LABEL_COLOURS[trial.label]
        axes[0].plot(_proximity(trial.leader, point), trial.leader[:, 2], color=colour,
                     alpha=0.5, lw=0.8)
        if trial.follower is not None:
            axes[1].plot(_proximity(trial.follower, point), trial.follower[:, 2], color=colour,
                         alpha=0.5, lw=0.8)
    for axis, who in zip(axes, ("leader", "follower"), strict=True):
        axis.plot(0.0, point[2], marker="*", color="k", ms=12, ls="none")
        axis.set(title=f"{who} right wrist", xlabel="proximity to the handover point (m)")
        axis.grid(alpha=0.3)
    axes[0].set_ylabel("height z (m)")
    axes[0].legend(handles=[*legend, Line2D([], [], marker="*", color="k", ls="none",
                                            label="handover point (wrists' midpoint)")],
                   loc="best")
    written.append(out / "demonstrations.png")
    figure.savefig(written[-1], dpi=dpi)
    plt.close(figure)

    figure, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True, constrained_layout=True)
    for trial in dataset.trials:
        segment, cleaned, _ = segment_wrist(trial)
        elapsed = trial.t - segment.onset_t
        colour = LABEL_COLOURS[trial.label]
        axes[0].plot(elapsed, speed(trial.t, cleaned), color=colour, alpha=0.5, lw=0.8)
        if trial.follower is not None:
            _, follower, _ = segment_wrist(trial, "follower")
            axes[1].plot(elapsed, speed(trial.t, follower), color=colour, alpha=0.5, lw=0.8)
    for axis, who in zip(axes, ("leader", "follower"), strict=True):
        axis.axvline(0.0, color="k", lw=0.8, ls=":")
        axis.set(title=f"{who} wrist speed", xlabel="time since the leader's onset (s)")
        axis.grid(alpha=0.3)
    axes[0].set_ylabel("speed (m/s)")
    axes[0].legend(handles=legend, loc="best")
    written.append(out / "speed_profiles.png")
    figure.savefig(written[-1], dpi=dpi)
    plt.close(figure)

    figure, axis = plt.subplots(figsize=(5.5, 5.5), constrained_layout=True)
    for trial in dataset.trials:
        colour = LABEL_COLOURS[trial.label]
        axis.plot(trial.leader[:, 0], trial.leader[:, 1], color=colour, alpha=0.5, lw=0.8)
        if trial.follower is not None:
            axis.plot(trial.follower[:, 0], trial.follower[:, 1], color=colour, alpha=0.5,
                      lw=0.8, ls="--")
    axis.plot(point[0], point[1], marker="*", color="k", ms=12, ls="none")
    axis.set(title="top view (leader solid, follower dashed)", xlabel="x (m)",
             ylabel=top_view_ylabel(dataset), aspect="equal")
    axis.grid(alpha=0.3)
    axis.legend(handles=legend, loc="best")
    written.append(out / "top_view.png")
    figure.savefig(written[-1], dpi=dpi)
    plt.close(figure)
    return written
