"""Adapting the evidence to one partner over a session.

A model calibrates its evidence on the partners it was trained on: in each part ``j`` of the
handover reach, the offset ``b_j`` centres the evidence where *those* partners' two actions
separate (:mod:`intent.recognizer`). A new partner may separate elsewhere: on the shipped
dataset, the partner who sits 10 cm further right than any other and whose handovers rise
least reads, to models that never saw such a partner, as handing over with evidence that
stays negative well into the reach. Over a session the robot sees each of its partner's
movements end, and where it ended tells what it was: nearer the handover point than the place
point, a handover, else a placement. After each completed movement the partner's statistics
keep, per bin ``j`` and action ``a``, the number ``n_aj`` of the partner's movements with
evidence in that bin and the sum ``s_aj`` of their mean calibrated evidence there (before the
evidence scale). The shift of bin ``j`` is

    c_j = n_j / (n_j + N0) * (s_hj / n_hj + s_pj / n_pj) / 2,    n_j = min(n_hj, n_pj),

the midpoint between the partner's two actions, shrunk toward the training partners' (0, by
the calibration) with the weight of ``N0`` movements, and 0 until the partner has shown both
actions in that bin. The recognizer counts ``e - c_j`` for a sample's calibrated evidence
``e`` (:func:`intent.recognizer.recognizer_step`). ``N0`` is the model's
``RecognizerConfig.partner_prior``, chosen in training on the calibration folds, each held-out
subject's trials replayed in the order they were recorded (:func:`adapted_evidence`,
:func:`intent.training.choose_partner_prior`); None
means no adaptation (models before it).

A session is one partner: a stream that restarts (its clock went back) starts a new one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynamics._checks import finite_number

__all__ = ["MAX_SHIFT_NATS", "PartnerState", "partner_initial_state", "partner_update",
           "end_point_label", "session_key", "adapted_evidence"]

#: Bound on one bin's shift (nats of calibrated evidence, per sample).
MAX_SHIFT_NATS = 5.0
_ACTIONS = ("handover", "place")


@dataclass(frozen=True, eq=False)
class PartnerState:
    """One partner's statistics: ``sums`` and ``counts``, per action (``handover``, ``place``)
    a tuple per bin of the sum of the movements' mean calibrated evidence (nats) and their
    number; ``shifts`` ``c_j`` per bin (nats); ``movements``, how many were counted. Empty
    tuples before the first movement."""

    sums: tuple = ((), ())
    counts: tuple = ((), ())
    shifts: tuple = ()
    movements: int = 0


def partner_initial_state() -> PartnerState:
    return PartnerState()


def _shifts(sums, counts, prior: float) -> tuple:
    shifts = []
    for s_h, n_h, s_p, n_p in zip(sums[0], counts[0], sums[1], counts[1], strict=True):
        n = min(n_h, n_p)
        c = 0.0 if n == 0 else n / (n + prior) * 0.5 * (s_h / n_h + s_p / n_p)
        shifts.append(float(np.clip(c, -MAX_SHIFT_NATS, MAX_SHIFT_NATS)))
    return tuple(shifts)


def partner_update(state: PartnerState, label: str, bin_means, prior: float) -> PartnerState:
    """Count one completed movement of the partner: ``label`` (``handover`` or ``place``), its
    mean calibrated evidence per bin ``bin_means`` (nats, NaN in bins it gave no evidence in)
    and the prior weight ``N0`` (movements, > 0). Non-finite means count as no evidence."""
    if label not in _ACTIONS:
        raise ValueError(f"a movement is a handover or a place, got {label!r}")
    prior = finite_number("partner prior", prior, 0.0, 1e6, low_open=True)
    means = [float(v) for v in bin_means]
    n_bins = len(means)
    sums = [list(s) if s else [0.0] * n_bins for s in state.sums]
    counts = [list(c) if c else [0] * n_bins for c in state.counts]
    if any(len(s) != n_bins for s in sums):
        raise ValueError(f"expected {len(sums[0])} bins, got {n_bins}")
    a = _ACTIONS.index(label)
    for j, value in enumerate(means):
        if np.isfinite(value):
            sums[a][j] += value
            counts[a][j] += 1
    sums_t, counts_t = tuple(tuple(s) for s in sums), tuple(tuple(c) for c in counts)
    return PartnerState(sums_t, counts_t, _shifts(sums_t, counts_t, prior),
                        state.movements + 1)


def end_point_label(position, handover_point, place_point) -> str:
    """What a movement that came to rest at ``position`` was: ``handover`` if nearer the
    handover point than the place point (all (3,), m), else ``place``."""
    position = np.asarray(position, dtype=float)
    near = np.linalg.norm(position - handover_point) < np.linalg.norm(position - place_point)
    return "handover" if near else "place"


def session_key(trial) -> tuple:
    """``(partner, (first timestamp, trial id))`` of a recorded trial (anything with
    ``subject``, ``t`` and ``trial_id``): sorted by it, trials fall into one session per
    partner, each in the order recorded."""
    return trial.subject, (float(trial.t[0]), trial.trial_id)


def adapted_evidence(evidence, edges, prior: float | None) -> list:
    """Held-out calibrated evidence as a recognizer adapting to each partner would count it.

    ``evidence``: ``[(label, e (n,), phase (n,), (partner, order))]``, the calibrated evidence
    of each trial's counted samples, their travelled part of the handover reach, and who the
    partner was and when the trial was recorded; ``edges``: the calibration's bin edges. Each
    partner's trials are replayed in increasing ``order``, each counted with the shifts of the
    partner's earlier trials and then counted into them (labelled by ``label``: in training
    the truth stands in for where each movement ended). Returns the evidence in the input's
    order, ``e - c_j`` per sample; ``prior`` None returns it unchanged."""
    if prior is None:
        return list(evidence)
    edges = np.asarray(edges, dtype=float)
    n_bins = edges.size - 1
    out = [None] * len(evidence)
    states: dict = {}
    for i in sorted(range(len(evidence)), key=lambda i: evidence[i][3]):
        label, e, phase, session = evidence[i]
        state = states.get(session[0], partner_initial_state())
        j = np.clip(np.searchsorted(edges, phase, side="right") - 1, 0, n_bins - 1)
        shifts = np.asarray(state.shifts) if state.shifts else np.zeros(n_bins)
        out[i] = (label, e - shifts[j], phase, session)
        means = [float(np.mean(e[j == b])) if np.any(j == b) else np.nan
                 for b in range(n_bins)]
        states[session[0]] = partner_update(state, label, means, prior)
    return out
