"""Figures of a trained handover model as PNG files (matplotlib, Agg backend, imported here only).

- ``leader_models.png``: as the paper's Fig. 3 (b-d), one row per DS (leader handover, leader
  place, follower): (b) the gating GMM in the y-z plane over the demonstrations with the GMR mean
  of z given y, (c) the joint GMM over ``[y, ydot]`` with the GMR mean ``ydot(y)``, (d) the same
  for ``[z, zdot]``. The y-z plane, not the proximity-height plane, because a linear marginal of
  a Gaussian is Gaussian and the proximity is not linear in x, y; in this capture frame the y
  axis (leader toward follower) carries the main displacement, as in the paper.
- ``coupling.png``: the paper's Fig. 4, the coupling GMM over the handover demonstrations with
  the GMR means +- 2 sd along the demonstrations' mean Psi path. For the paper's coupling
  (:class:`dynamics.cds.CoupledDS`), the GMM over ``[proximity, height, x_F]`` in the planes
  (a) leader proximity vs leader height (``Psi``, about the handover point), (b) leader
  proximity vs the follower's y and (c) leader height vs the follower's height, both about the
  handover point (the paper's proximity and height coordinates of the follower: Fig. 4 (a) and
  (b)). For the meeting coupling (:mod:`dynamics.meeting`), the GMM over ``[progress, speed,
  lambda, mu]`` in the planes (a) leader progress vs leader speed (the phase of the leader's
  reach, ``Psi``), (b) leader progress vs the follower's fraction ``lambda`` of the way to the
  leader's hand and (c) leader progress vs the follower's rise ``mu`` above that line.
- ``llr.png``: the accumulated evidence ``S`` (nats) of the first handover and the first place
  trial streamed through the pipeline, with the SPRT thresholds, the decided stretches shaded
  and their starts marked, and the filtered leader speed (samples the filter's gate rejected
  marked) on a second axis; below, the evidence calibration (gain and offset per part of the
  handover reach travelled).

Every GMM is drawn as its components' 1 and 2 sd ellipses (Mahalanobis distance 1 and 2 of the
2-D marginal). Demonstrations are the RTS-smoothed tracks the training uses; for the DS panels,
their main motions (onset to arrival) in the frame the model was fitted in: the leader models'
blended onset frame (:func:`intent.recognizer.onset_frame`), the follower's translated to end on
its attractor.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from dynamics.gmm import GMMParams  # noqa: E402
from dynamics.gmr import gmr_conditioner, gmr_mean, gmr_predict  # noqa: E402
from dynamics.seds import SEDSParams, seds_velocity  # noqa: E402
from intent.bundle import HandoverModel  # noqa: E402
from intent.kalman import filter_track  # noqa: E402
from intent.pipeline import run_trial  # noqa: E402
from intent.recognizer import LeaderModel, onset_frame  # noqa: E402
from intent.training import (  # noqa: E402
    coupling_rows,
    coupling_tracks,
    movement_origin,
    paper_coupling_rows,
    smooth_trials,
    true_runs,
)
from sim.data.recordings import Dataset  # noqa: E402
from sim.plots.dataset import LABEL_COLOURS  # noqa: E402

__all__ = ["plot_model", "marginal_gmm", "ellipse"]

#: Mahalanobis radii of the drawn GMM contours.
SIGMAS = (1.0, 2.0)
GMM_COLOUR = "#6a3d9a"
MEAN_COLOUR = "k"
SPEED_COLOUR = "grey"
#: Joint-GMM dimensions ``[x - x*, xdot]`` of each DS panel (b, c, d) and their axis names.
DS_PANELS = (((1, 2), "y (m)", "z (m)", "(b) z given y"),
             ((1, 4), "y (m)", "ydot (m/s)", "(c) ydot given y"),
             ((2, 5), "z (m)", "zdot (m/s)", "(d) zdot given z"))
#: Axis names of the couplings' inputs.
PROGRESS_LABEL = "leader progress to the handover point"
PROXIMITY_LABEL = "leader proximity to the handover point (m)"
HEIGHT_LABEL = "leader height about the handover point (m)"
#: Samples of the mean Psi path (onset to arrival, common phase).
N_PHASE = 100
#: Margin around the demonstrations, as a fraction of their range, in the axis limits.
PAD = 0.15


def marginal_gmm(params: GMMParams, dims, offset=None) -> GMMParams:
    """The marginal of a GMM over ``dims``, optionally shifted.

    Parameters
    ----------
    params : GMMParams
        Joint mixture over ``D`` dimensions.
    dims : sequence of int
        Kept dimensions, in order.
    offset : array_like, shape (len(dims),), optional
        Added to every mean (e.g. the attractor, to go from the attractor frame to the world).

    Returns
    -------
    GMMParams
        Means ``params.means[:, dims] + offset`` and covariances ``params.covariances[:, dims,
        dims]`` (marginalising a Gaussian keeps its rows and columns).
    """
    dims = np.asarray(dims, dtype=np.intp)
    shift = np.zeros(dims.size) if offset is None else np.asarray(offset, dtype=float)
    return GMMParams(params.priors, params.means[:, dims] + shift,
                     params.covariances[:, dims[:, None], dims[None, :]])


def ellipse(mean, covariance, radius: float, n_points: int = 72) -> np.ndarray:
    """Closed path at Mahalanobis distance ``radius`` from a 2-D Gaussian's mean.

    With ``covariance = L L^T``, ``mean + radius L u`` over unit vectors ``u`` traces
    ``(x - mean)^T covariance^{-1} (x - mean) = radius^2``.

    Parameters
    ----------
    mean : array_like, shape (2,)
    covariance : array_like, shape (2, 2)
        SPD.
    radius : float
        Mahalanobis distance (sd).
    n_points : int
        Points on the path; the last equals the first.

    Returns
    -------
    ndarray, shape (n_points, 2)
    """
    angles = 2.0 * np.pi * np.arange(n_points) / (n_points - 1)
    circle = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return np.asarray(mean) + radius * circle @ np.linalg.cholesky(covariance).T


def _draw_gmm(axis, params: GMMParams) -> None:
    """The 1 and 2 sd ellipses and the means of a 2-D GMM."""
    for mean, cov in zip(params.means, params.covariances, strict=True):
        inner = ellipse(mean, cov, SIGMAS[0])
        axis.fill(inner[:, 0], inner[:, 1], color=GMM_COLOUR, alpha=0.18, lw=0)
        for radius, style in zip(SIGMAS, ("-", "--"), strict=True):
            path = ellipse(mean, cov, radius)
            axis.plot(path[:, 0], path[:, 1], color=GMM_COLOUR, lw=1.1, ls=style)
    axis.plot(params.means[:, 0], params.means[:, 1], "+", color=GMM_COLOUR, ms=9, mew=1.6)


def _draw_demonstrations(axis, demos, dims, colour) -> None:
    """Columns ``dims`` of each demonstration, and axis limits fitted to them (components far
    from every demonstration are clipped rather than shrinking the data to a line)."""
    for demo in demos:
        axis.plot(demo[:, dims[0]], demo[:, dims[1]], color=colour, alpha=0.45, lw=0.8)
    data = np.vstack(demos)[:, list(dims)]
    lower, upper = data.min(axis=0), data.max(axis=0)
    pad = PAD * (upper - lower)
    axis.set(xlim=(lower[0] - pad[0], upper[0] + pad[0]),
             ylim=(lower[1] - pad[1], upper[1] + pad[1]))


def _gmm_legend_handles(mean_label: str) -> list:
    return [Line2D([], [], color="grey", alpha=0.6, label="demonstrations (smoothed)"),
            Patch(facecolor=GMM_COLOUR, alpha=0.3, edgecolor=GMM_COLOUR,
                  label="GMM component, 1 sd"),
            Line2D([], [], color=GMM_COLOUR, ls="--", label="2 sd"),
            Line2D([], [], color=MEAN_COLOUR, lw=2.0, label=mean_label)]


def _mean_path(pieces) -> np.ndarray:
    """Pieces ``(n_i, d)`` resampled on a common phase in [0, 1] and averaged: ``(N_PHASE, d)``."""
    phase = np.linspace(0.0, 1.0, N_PHASE)
    return np.mean([np.stack([np.interp(phase, np.linspace(0.0, 1.0, piece.shape[0]), column)
                              for column in piece.T], axis=1) for piece in pieces], axis=0)


def _main_motions(model: HandoverModel, trials, wrist: str, ds: SEDSParams,
                  leader: LeaderModel | None = None) -> list[np.ndarray]:
    """Smoothed main motions as ``[x, xdot]`` rows ``(n_steps, 6)`` (m, m/s) as
    :func:`intent.training.train_handover_model` fits them: in ``leader``'s onset frame, or
    translated to end on ``ds``'s attractor."""
    demos = []
    for track in smooth_trials(model.kalman, trials, wrist):
        span = slice(track.onset, track.arrival + 1)
        if leader is not None and leader.onset_reference is not None:
            origin = movement_origin(track.positions, track.velocities, model.gate.moving_speed)
            positions = onset_frame(track.positions[span], origin, leader.onset_reference,
                                    leader.reach_m)
        else:
            positions = track.positions[span] - track.positions[track.arrival] + ds.attractor
        demos.append(np.hstack([positions, track.velocities[span]]))
    return demos


def _with_follower(trials) -> list:
    return [trial for trial in trials if trial.follower is not None
            and np.isfinite(trial.follower).any()]


def _draw_ds_row(axes, ds: SEDSParams, demos, colour, who: str) -> None:
    """Panels (b-d) of one DS: marginal joint GMMs and 1-D GMR means over the demonstrations.

    The velocity panels also show the DS itself, ``f(x)`` of the full 3-D position, along the
    mean demonstration: the 1-D GMR mean marginalises the other coordinates and can differ.
    """
    joint = ds.joint_gmm()
    # Position dimensions go back to the world frame; velocities need no shift.
    offset = np.concatenate([ds.attractor, np.zeros(3)])
    data = np.vstack(demos)
    path = _mean_path([demo[:, :3] for demo in demos])
    along = np.hstack([path, seds_velocity(ds, path)])
    for axis, (dims, xlabel, ylabel, what) in zip(axes, DS_PANELS, strict=True):
        _draw_demonstrations(axis, demos, dims, colour)
        _draw_gmm(axis, marginal_gmm(joint, dims, offset[list(dims)]))
        grid = np.linspace(data[:, dims[0]].min(), data[:, dims[0]].max(), 200)
        mean = gmr_mean(gmr_conditioner(joint, [dims[0]], [dims[1]]),
                        (grid - offset[dims[0]])[:, None])[:, 0] + offset[dims[1]]
        axis.plot(grid, mean, color=MEAN_COLOUR, lw=2.0)
        if dims[1] >= 3:
            axis.plot(along[:, dims[0]], along[:, dims[1]], color=MEAN_COLOUR, lw=1.4, ls="-.")
        axis.plot(offset[dims[0]], offset[dims[1]], marker="*", color="k", ms=12, ls="none")
        axis.set(title=f"{who} (K={ds.n_components}): {what}", xlabel=xlabel, ylabel=ylabel)
        axis.grid(alpha=0.3)


def _leader_models_figure(model: HandoverModel, dataset: Dataset):
    handover = dataset.with_label("handover")
    rows = [("leader handover", model.leader_handover, handover, "leader", "handover"),
            ("leader place", model.leader_place, dataset.with_label("place"), "leader",
             "place"),
            ("follower", LeaderModel(model.cds.slave), _with_follower(handover), "follower",
             "handover")]
    rows = [row for row in rows if row[2]]
    figure, axes = plt.subplots(len(rows), 3, figsize=(14, 4.0 * len(rows)), squeeze=False,
                                constrained_layout=True)
    for row_axes, (who, readout, trials, wrist, label) in zip(axes, rows, strict=True):
        ds = readout.ds
        demos = _main_motions(model, trials, wrist, ds, readout)
        _draw_ds_row(row_axes, ds, demos, LABEL_COLOURS[label], who)
    handles = [*_gmm_legend_handles("1-D GMR mean"),
               Line2D([], [], color=MEAN_COLOUR, lw=1.4, ls="-.",
                      label="DS f(x) along the mean demonstration"),
               Line2D([], [], marker="*", color="k", ls="none", label="attractor")]
    figure.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=9)
    return figure


def _coupling_rows(model: HandoverModel, trials) -> tuple[list[np.ndarray], np.ndarray]:
    """The coupling demonstrations and their mean Psi path.

    Returns
    -------
    demos : list of ndarray, each (n_steps, D)
        The coupling GMM's rows over each whole trial (causally filtered leader, smoothed
        follower), as trained: ``[progress, speed, lambda, mu]`` (meeting) or ``[proximity,
        height, x_F, y_F, z_F]`` (paper).
    psi_path : ndarray, shape (N_PHASE, 2)
        The leader's Psi from motion onset to arrival, resampled on a common phase and averaged
        over the trials.
    """
    leaders = [filter_track(model.kalman, trial.t, trial.leader) for trial in trials]
    tracks = coupling_tracks(trials, leaders, smooth_trials(model.kalman, trials, "follower"),
                             model.gate.moving_speed)
    if model.coupling_kind == "meeting":
        demos = [coupling_rows(track, model.cds.phase, model.cds.offset) for track in tracks]
    else:
        demos = [paper_coupling_rows(track, model.cds.psi) for track in tracks]
    motions = []
    for trial, track, demo, smooth in zip(
            trials, tracks, demos, smooth_trials(model.kalman, trials, "leader"), strict=True):
        span = slice(*np.searchsorted(track[0], trial.t[[smooth.onset, smooth.arrival]]))
        motions.append(demo[span, :2])
    return demos, _mean_path(motions)


def _draw_coupling_output(axis, model: HandoverModel, demos, dims, x, mean, sd, offset=0.0):
    """One output panel: demonstrations and the GMM in the plane ``dims`` (the output's
    column shifted by ``offset``), and the GMR mean +- 2 sd against ``x``."""
    _draw_demonstrations(axis, [demo - np.eye(demo.shape[1])[dims[1]] * offset
                                for demo in demos], dims, LABEL_COLOURS["handover"])
    shift = np.zeros(model.coupling_gmm.n_dims)
    shift[dims[1]] = -offset
    _draw_gmm(axis, marginal_gmm(model.coupling_gmm, dims, shift[list(dims)]))
    axis.fill_between(x, mean - 2.0 * sd, mean + 2.0 * sd, color=MEAN_COLOUR, alpha=0.12, lw=0)
    axis.plot(x, mean, color=MEAN_COLOUR, lw=2.0)
    axis.plot(x[0], mean[0], "o", color=MEAN_COLOUR, ms=5)


def _coupling_figure(model: HandoverModel, dataset: Dataset):
    trials = _with_follower(dataset.with_label("handover"))
    # Drawn over handover demonstrations with a follower: without one there is nothing to show.
    if not trials:
        return None
    figure, (phase_axis, *output_axes) = plt.subplots(1, 3, figsize=(15, 4.6),
                                                      constrained_layout=True)
    demos, psi_path = _coupling_rows(model, trials)
    _draw_demonstrations(phase_axis, demos, (0, 1), LABEL_COLOURS["handover"])
    _draw_gmm(phase_axis, marginal_gmm(model.coupling_gmm, (0, 1)))
    phase_axis.plot(psi_path[:, 0], psi_path[:, 1], color=MEAN_COLOUR, lw=1.4, ls="-.")
    mean, cov = gmr_predict(model.cds.coupling, psi_path)
    sd = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
    # The trials drawn are the plotted dataset's, not (or not only) those the GMM was fitted on.
    drawn_over = f"drawn over the plotted dataset's {len(trials)} handovers"
    if model.coupling_kind == "meeting":
        phase_axis.set(title="(a) Psi: the phase of the leader's reach", xlabel=PROGRESS_LABEL,
                       ylabel="leader speed (m/s)")
        outputs = (("(b) E[lambda | Psi]", "follower's fraction of the way to the leader's hand",
                    (0, 2), 0, 0.0, PROGRESS_LABEL),
                   ("(c) E[mu | Psi]", "follower's rise above that line (per unit length)",
                    (0, 3), 1, 0.0, PROGRESS_LABEL))
        title = (f"meeting coupling GMM (K={model.coupling_gmm.n_components}, fitted in "
                 f"training) {drawn_over}, alpha = {model.cds.alpha:g}")
    else:
        h = model.handover_point
        phase_axis.set(title="(a) Psi: the leader's hand about the handover point",
                       xlabel=PROXIMITY_LABEL, ylabel=HEIGHT_LABEL)
        # The paper's proximity and height coordinates of the follower: y and z about the
        # handover point (columns 3 and 4: x_F, y_F, z_F follow Psi).
        outputs = (("(b) proximity: E[y_F | Psi]", "follower's y about the handover point (m)",
                    (0, 3), 1, h[1], PROXIMITY_LABEL),
                   ("(c) height: E[z_F | Psi]",
                    "follower's height about the handover point (m)", (1, 4), 2, h[2],
                    HEIGHT_LABEL))
        title = (f"the paper's coupling GMM (K={model.coupling_gmm.n_components}, fitted in "
                 f"training) {drawn_over}, alpha = {model.cds.alpha:g}, "
                 f"beta = {model.cds.beta:g}")
    for axis, (name, ylabel, dims, j, offset, xlabel) in zip(output_axes, outputs, strict=True):
        _draw_coupling_output(axis, model, demos, dims, psi_path[:, dims[0]],
                              mean[:, j] - offset, sd[:, j], offset)
        axis.set(title=f"{name} along the mean Psi path", xlabel=xlabel, ylabel=ylabel)
    for axis in (phase_axis, *output_axes):
        axis.grid(alpha=0.3)
    handles = [*_gmm_legend_handles("GMR mean +- 2 sd (o: leader onset)"),
               Line2D([], [], color=MEAN_COLOUR, lw=1.4, ls="-.", label="mean Psi path")]
    figure.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=9)
    figure.suptitle(title)
    return figure


def _draw_decisions(axis, elapsed, llr, decision) -> str:
    """Shade each decided stretch in its action's colour and mark where it starts; returns the
    verdict for the title (the decision standing at the end, and since when)."""
    starts = []
    for label in ("handover", "place"):
        for start, stop in true_runs(decision == label):
            axis.axvspan(elapsed[start], elapsed[stop - 1], color=LABEL_COLOURS[label],
                         alpha=0.15, lw=0)
            axis.axvline(elapsed[start], color=LABEL_COLOURS[label], lw=1.2)
            axis.plot(elapsed[start], llr[start], "o", color=LABEL_COLOURS[label])
            starts.append(start)
    if decision[-1] == "undecided":
        return "undecided at the end"
    last = max(starts)
    changes = f", after {len(starts) - 1} earlier decision(s)" if len(starts) > 1 else ""
    return f"decided {decision[last]} at {elapsed[last]:.2f} s{changes}"


def _draw_speed(axis, elapsed, run, moving_speed: float) -> list:
    """The filtered leader speed on a second axis; returns its legend handles."""
    speed = np.linalg.norm(run.column("velocity"), axis=1)
    rejected = run.column("kalman_event") == "outlier"
    speed_axis = axis.twinx()
    speed_axis.plot(elapsed, speed, color=SPEED_COLOUR, lw=0.9, alpha=0.8)
    speed_axis.plot(elapsed[rejected], speed[rejected], "x", color=SPEED_COLOUR, ms=4)
    speed_axis.axhline(moving_speed, color=SPEED_COLOUR, ls=":", lw=0.9)
    speed_axis.set_ylabel("filtered leader speed (m/s)", color=SPEED_COLOUR)
    speed_axis.tick_params(axis="y", colors=SPEED_COLOUR)
    speed_axis.set_ylim(bottom=0.0)
    return [Line2D([], [], color=SPEED_COLOUR, label="filtered leader speed (right)"),
            Line2D([], [], color=SPEED_COLOUR, marker="x", ls="none",
                   label="sample rejected by the filter"),
            Line2D([], [], color=SPEED_COLOUR, ls=":",
                   label=f"moving threshold {moving_speed:.2f} m/s")]


def _draw_llr(axis, model: HandoverModel, trial) -> list:
    """One trial's evidence ``S`` over time, thresholds, decisions and the leader speed; returns
    the legend handles."""
    run = run_trial(model, trial.t, trial.leader)
    elapsed = run.column("t") - trial.t[0]
    llr, decision = run.column("llr"), run.column("decision")
    config = model.recognizer
    verdict = _draw_decisions(axis, elapsed, llr, decision)
    axis.axhline(config.upper, color=LABEL_COLOURS["handover"], ls="--", lw=1.0,
                 label=f"upper threshold {config.upper:.2f} (handover)")
    axis.axhline(config.lower, color=LABEL_COLOURS["place"], ls="--", lw=1.0,
                 label=f"lower threshold {config.lower:.2f} (place)")
    axis.axhline(0.0, color="k", lw=0.5)
    axis.plot(elapsed, llr, color="k", lw=1.6, label="evidence S (left)")
    axis.set_zorder(1)
    axis.patch.set_visible(False)
    speed_handles = _draw_speed(axis, elapsed, run, config.moving_speed)
    axis.set(title=f"{trial.trial_id} (recorded {trial.label}): {verdict}",
             xlabel="time since the trial's first sample (s)",
             ylabel="accumulated evidence S (nats)")
    axis.grid(alpha=0.3)
    handles, _ = axis.get_legend_handles_labels()
    return handles + speed_handles


def _draw_calibration(axis, config) -> None:
    """The evidence calibration: gain ``g_j`` (left) and offset ``b_j`` (right) per bin of the
    travelled part of the handover reach."""
    edges = np.asarray(config.phase_edges)
    gains = np.append(config.phase_gains, config.phase_gains[-1])
    offsets = np.append(config.phase_offsets, config.phase_offsets[-1])
    axis.step(edges, gains, where="post", color="k", lw=1.6)
    axis.set(ylim=(-0.05, 1.1), xlim=(edges[0], min(edges[-1], 1.0)),
             xlabel="travelled part w_h of the handover reach",
             ylabel="gain g_j (black)",
             title=f"evidence calibration: a sample counts evidence_scale g_j (clip(l_h - l_p) "
                   f"+ b_j), evidence_scale = {config.evidence_scale:.3f}")
    twin = axis.twinx()
    twin.step(edges, offsets, where="post", color=LABEL_COLOURS["place"], lw=1.2, ls="--")
    twin.set_ylabel("offset b_j (nats, dashed)", color=LABEL_COLOURS["place"])
    axis.grid(alpha=0.3)


def _llr_figure(model: HandoverModel, dataset: Dataset):
    trials = [dataset.with_label(label)[0] for label in ("handover", "place")
              if dataset.with_label(label)]
    figure, axes = plt.subplots(len(trials) + 1, 1, figsize=(10, 4.0 * len(trials) + 2.8),
                                squeeze=False, constrained_layout=True,
                                height_ratios=[4.0] * len(trials) + [2.4])
    handles = [_draw_llr(axis, model, trial) for axis, trial in zip(axes[:-1, 0], trials,
                                                                     strict=True)]
    _draw_calibration(axes[-1, 0], model.recognizer)
    # Every panel has the same thresholds and speeds: one legend for all.
    figure.legend(handles=handles[0], loc="outside lower center", ncols=3, fontsize=9)
    return figure


FIGURES = {"leader_models.png": _leader_models_figure,
           "coupling.png": _coupling_figure,
           "llr.png": _llr_figure}


def plot_model(model: HandoverModel, dataset: Dataset, out: Path | str,
               dpi: int = 120) -> list[Path]:
    """Write the model figures (see the module docstring) into ``out`` (created if needed).

    Parameters
    ----------
    model : HandoverModel
    dataset : Dataset
        Demonstrations to draw the models over (usually the training dataset); the LLR figure
        streams its first handover and its first place trial.
    out : path-like
        Output folder.
    dpi : int
        Resolution of the PNG files.

    Returns
    -------
    list of Path
        The files written: ``coupling.png`` only when ``dataset`` has a handover trial with
        follower data (a human-robot recording has none).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, draw in FIGURES.items():
        figure = draw(model, dataset)
        if figure is None:
            continue
        written.append(out / name)
        figure.savefig(written[-1], dpi=dpi)
        plt.close(figure)
    return written
