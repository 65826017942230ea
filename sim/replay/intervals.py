"""How sure the pooled figures are: a bootstrap over the held-out subjects.

The held-out trials are not independent draws: each subject's trials share one partner's
way of moving, and a partner unlike the training ones gets several of them wrong together.
So the unit resampled is the subject (a cluster bootstrap): each resample draws as many
held-out subjects as there are, with replacement, and takes every trial of each subject
drawn, once per draw. The interval of a figure is the central ``level`` of its resampled
values (percentile bootstrap). A difference between two methods is resampled paired, both
methods on the same subjects, so that what the subjects share cancels.

With few subjects (the shipped dataset holds out eight in all) the intervals are coarse and
somewhat too narrow (a percentile bootstrap of ``n`` clusters spreads like ``sqrt((n - 1) /
n)`` of the truth): they say which differences are beyond what the subjects' draw would give,
not more.
"""

from __future__ import annotations

import numpy as np

from intent.training import harmonic_mean
from sim.replay.compare import METHODS
from sim.replay.evaluation import FRACTIONS

__all__ = ["RESAMPLES", "LEVEL", "subject_intervals"]

#: Resamples of the held-out subjects.
RESAMPLES = 2000
#: Central part of the resampled values an interval covers.
LEVEL = 0.95


def _method_table(records: list[dict], name: str) -> dict:
    """One method's per-trial indicators (each ``(n,)``, ``forced (n, len(FRACTIONS))``), as
    floats so that they weigh: right, placement, placement taken for a handover, handover
    missed, the fraction seen at the decision clipped to [0, 1] (1: undecided), and forced
    right at each observed fraction. ``decided`` says whether the method decides on its own."""
    labels = np.array([r["label"] for r in records])
    methods = [r["methods"][name] for r in records]
    forced = np.array([[m["forced"][str(f)] == label for f in FRACTIONS]
                       for m, label in zip(methods, labels, strict=True)], float)
    table = {"place": (labels == "place").astype(float),
             "handover": (labels == "handover").astype(float), "forced": forced,
             "decided": all(m["decision"] is not None for m in methods)}
    if table["decided"]:
        decision = np.array([m["decision"] for m in methods])
        table["right"] = (decision == labels).astype(float)
        table["false"] = table["place"] * (decision == "handover")
        table["missed"] = table["handover"] * (decision != "handover")
        table["seen"] = np.array([1.0 if m["decision_fraction"] is None
                                  else min(max(m["decision_fraction"], 0.0), 1.0)
                                  for m in methods])
    return table


def _figures(table: dict, weights: np.ndarray) -> dict:
    """The figures of one method under trial ``weights (R, n)``: each ``(R,)`` (NaN where a
    resample has no trial of the kind a rate is over), ``accuracy_by_fraction (R, F)``."""
    with np.errstate(invalid="ignore", divide="ignore"):
        total = weights.sum(axis=1)
        figures = {"accuracy_by_fraction": weights @ table["forced"] / total[:, None]}
        if table["decided"]:
            accuracy = weights @ table["right"] / total
            figures.update(
                accuracy=accuracy,
                false_handover_rate=weights @ table["false"] / (weights @ table["place"]),
                missed_handover_rate=weights @ table["missed"] / (weights @ table["handover"]),
                hm=harmonic_mean(accuracy, weights @ table["seen"] / total))
    return figures


def _interval(values: np.ndarray, level: float) -> list | None:
    """The central ``level`` of ``values (R, ...)`` along the first axis, NaN left out:
    ``[low, high]`` (arrays for more axes), None if every value is NaN."""
    if np.all(np.isnan(values)):
        return None
    tail = 50.0 * (1.0 - level)
    low, high = np.nanpercentile(values, [tail, 100.0 - tail], axis=0)
    return [low.tolist(), high.tolist()] if np.ndim(low) else [float(low), float(high)]


def _by_fraction(low_high: list) -> dict:
    """``{"0.1": [low, high], ...}`` from ``[low (F,), high (F,)]``."""
    return {str(f): [lo, hi] for f, lo, hi in zip(FRACTIONS, *low_high, strict=True)}


def subject_intervals(records: list[dict], resamples: int = RESAMPLES, level: float = LEVEL,
                      seed: int = 0) -> dict:
    """Subject-bootstrap intervals of every method's pooled figures, and of ours minus each
    other method's.

    Parameters
    ----------
    records : list of dict
        Held-out trial records of :func:`sim.replay.compare.method_records` (every method on
        the same trials), each with its ``subject``.
    resamples : int
    level : float
        In (0, 1).
    seed : int
        Seeds the resampling (the same records and seed give the same intervals).

    Returns
    -------
    dict
        ``{"level", "resamples", "subjects", "methods": {METHOD: {FIGURE: [low, high],
        "accuracy_by_fraction": {"0.1": [low, high], ...}}}, "ours_minus": {METHOD: {FIGURE:
        {"value", "interval"}, "accuracy_by_fraction": {"0.1": {"value", "interval"}}}}}``.
        FIGURE is ``accuracy``, ``false_handover_rate``, ``missed_handover_rate`` and ``hm``
        for a method that decides on its own (under ``ours_minus``: ``accuracy`` and ``hm``
        where both decide); ``value`` is the difference on the trials as they are.
    """
    subjects = sorted({r["subject"] for r in records})
    column = {s: j for j, s in enumerate(subjects)}
    cluster = np.array([column[r["subject"]] for r in records])
    rng = np.random.default_rng(seed)
    draws = rng.integers(len(subjects), size=(resamples, len(subjects)))
    counts = np.stack([np.bincount(row, minlength=len(subjects)) for row in draws])
    weights = counts[:, cluster].astype(float)
    observed = np.ones((1, len(records)))
    names = [m for m in METHODS if all(m in r["methods"] for r in records)]
    tables = {name: _method_table(records, name) for name in names}
    resampled = {name: _figures(tables[name], weights) for name in names}
    point = {name: _figures(tables[name], observed) for name in names}
    report = {"level": level, "resamples": resamples, "subjects": len(subjects),
              "methods": {}, "ours_minus": {}}
    for name in names:
        entry = {key: _interval(values, level) for key, values in resampled[name].items()
                 if key != "accuracy_by_fraction"}
        entry["accuracy_by_fraction"] = _by_fraction(
            _interval(resampled[name]["accuracy_by_fraction"], level))
        report["methods"][name] = entry
    for name in (n for n in names if n != "ours"):
        keys = [k for k in ("accuracy", "hm") if k in resampled[name] and k in resampled["ours"]]
        entry = {key: {"value": float(point["ours"][key][0] - point[name][key][0]),
                       "interval": _interval(resampled["ours"][key] - resampled[name][key],
                                             level)} for key in keys}
        difference = resampled["ours"]["accuracy_by_fraction"] - resampled[name][
            "accuracy_by_fraction"]
        value = point["ours"]["accuracy_by_fraction"][0] - point[name]["accuracy_by_fraction"][0]
        entry["accuracy_by_fraction"] = {
            f: {"value": float(v), "interval": interval} for (f, interval), v in
            zip(_by_fraction(_interval(difference, level)).items(), value, strict=True)}
        report["ours_minus"][name] = entry
    return report
