"""Would more per-sample features tell the actions apart better than the leader DS's
likelihood ratio? Measured on training subjects only (issue 12, sixth phase; the table of
docs/recognition.md).

For each of the dataset's folds (``folds.csv``), the default training on its training
subjects is run, and each of its calibration folds' held-out trials is read by that
calibration fold's own leader DS, filter, moving speed and onset reference (as training reads
it, with the model's covariance inflations). Per moving sample, besides the recognizer's
``d`` (the clipped log-likelihood ratio of the velocity given the position, in the onset
frame), candidate features:

- ``world``: the same ratio with the position read in the world frame (``x' = x``);
- ``position``: the ratio of the two GMMs' marginal densities of the position (is the hand
  where handover paths go?), onset frame;
- ``direction``: the difference of the cosines between the velocity and each DS's predicted
  velocity;
- ``speed``: the difference of ``|log(|v| / |f_a(x)|)|`` (how far the speed is from each DS's);
- ``displacement``: ``x - o``, the three coordinates travelled from the movement's origin.

A feature set is fused as the recognizer calibrates ``d`` alone: per bin of the travelled part
of the handover reach, a logistic regression of the action on the features (both actions and
every trial weighted equally), fitted on the other calibration folds and applied to the
held-out one (cross-fitted; the first bin counts nothing). Scored by the forced accuracy of
the sign of the summed fused evidence (:func:`intent.training.evidence_forced_accuracy`, mean
over 10 ... 100 % of each trial's moving samples, and at 30 ... 60 %), pooled over every
calibration fold of every outer fold. The recognizer's ``d`` alone and with the best
addition are also replayed through the stopping rule as ``tests/stopping_rule_candidates.py``
replays a design (each training subject held out in turn, the partner prior and the stopping
rule chosen on the others, the default candidates). No outer held-out trial is read. Prints
two Markdown tables:

    PYTHONPATH=. python tests/evidence_fusion.py [DATASET] [--workers N]
"""

from __future__ import annotations

import time

import numpy as np

SETS = (("d",), ("d", "world"), ("d", "position"), ("d", "direction"), ("d", "speed"),
        ("d", "displacement"), ("d", "world", "direction"),
        ("d", "world", "position", "direction", "speed", "displacement"),
        ("world",), ("direction",))
FRACTIONS = (0.3, 0.4, 0.5, 0.6)
#: The sets also replayed through the stopping rule.
REPLAYED = (("d",), ("d", "world"))


def _features(models, inflations, reference, positions, velocities, origin, clip) -> dict:
    """Every candidate feature of one movement's moving samples ``(n, 3)``: name -> ``(n,)``
    or ``(n, 3)``."""
    from scipy.special import logsumexp

    from dynamics.gmr import _log_joint, gmr_log_density, gmr_mean
    from intent.recognizer import LeaderModel, _offset

    def read(frame_reference):
        out = []
        for label, c in zip(("handover", "place"), inflations, strict=True):
            model = LeaderModel(models[label][0], c, frame_reference, models[label][1])
            x = _offset(model, positions, origin)
            mean = gmr_mean(model.readout, x)
            speed = np.linalg.norm(velocities, axis=1)
            predicted = np.linalg.norm(mean, axis=1)
            out.append({"ll": gmr_log_density(model.readout, x, velocities),
                        "marginal": logsumexp(_log_joint(model.readout, x), axis=0),
                        "cos": np.sum(mean * velocities, axis=1) / np.maximum(
                            speed * predicted, 1e-12),
                        "speed": np.abs(np.log(np.maximum(speed, 1e-12)
                                               / np.maximum(predicted, 1e-12)))})
        return out

    (h, p), (hw, pw) = read(reference), read(None)
    return {"d": np.clip(h["ll"] - p["ll"], -clip, clip),
            "world": np.clip(hw["ll"] - pw["ll"], -clip, clip),
            "position": np.clip(h["marginal"] - p["marginal"], -clip, clip),
            "direction": h["cos"] - p["cos"], "speed": h["speed"] - p["speed"],
            "displacement": positions - origin}


def inner_features(train_trials, seed: int = 0) -> list[tuple]:
    """``[(label, {feature: (n,) or (n, 3)}, phase (n,), calibration fold, (subject,
    order))]`` of every calibration-fold held-out trial of the default training on
    ``train_trials``."""
    import intent.training as training
    from intent.recognizer import travelled_fraction

    kept = []
    calibrate = training._calibrate

    def keep(trials, folds, options):
        result = calibrate(trials, folds, options)
        for k, fold in enumerate(folds):
            models = {label: (fit.result()[0], fit.reach_m) for label, fit in fold.fits.items()}
            front = fold.front
            for i, (positions, velocities, updated) in zip(fold.held_out, front["held_out"],
                                                           strict=True):
                origin = training.movement_origin(positions, velocities, front["moving_speed"])
                moving = (np.linalg.norm(velocities, axis=1) > front["moving_speed"]) & updated
                if moving.sum() <= 2:
                    continue
                features = _features(models, result[:2], front["onset_reference"],
                                     positions[moving], velocities[moving], origin, options.clip)
                ok = np.all(np.isfinite(np.column_stack(list(features.values()))), axis=1)
                kept.append((trials[i].label, {n: f[ok] for n, f in features.items()},
                             travelled_fraction(positions[moving], origin,
                                                models["handover"][1])[ok], k,
                             training.session_key(trials[i])))
        return result

    training._calibrate = keep
    try:
        training.train_handover_model(train_trials, np.random.default_rng(seed))
    finally:
        training._calibrate = calibrate
    return kept


def _bins(phase, edges):
    last = len(edges) - 2
    return [(phase >= lo) & ((phase < hi) | (j == last))
            for j, (lo, hi) in enumerate(zip(edges[:-1], edges[1:], strict=True))]


def _matrix(features: dict, names) -> np.ndarray:
    return np.column_stack([features[n].reshape(len(features["d"]), -1) for n in names])


def _fit(items, names, edges) -> list:
    """Per bin, the logistic regression of the action on the features of ``items``."""
    from sklearn.linear_model import LogisticRegression

    labels = [item[0] for item in items]
    fits = []
    for j in range(len(edges) - 1):
        X, y, w = [], [], []
        for label, features, phase, *_ in items:
            mask = _bins(phase, edges)[j]
            if mask.any():
                X.append(_matrix(features, names)[mask])
                y.append(np.full(mask.sum(), label == "handover"))
                w.append(np.full(mask.sum(), 1.0 / (mask.sum() * labels.count(label))))
        w = np.concatenate(w)
        fits.append(LogisticRegression(C=1e6, max_iter=1000).fit(
            np.concatenate(X), np.concatenate(y), sample_weight=w / w.mean()))
    return fits


def fused_evidence(items, names, edges) -> list[tuple]:
    """``[(label, e (m,), phase (m,), (subject, order))]``: each calibration fold's trials read
    with the fusion fitted to the other folds (log-odds per sample), the first bin's samples
    left out (they count nothing, as a bin of gain 0 in the recognizer)."""
    out = []
    for k in sorted({item[3] for item in items}):
        fits = _fit([item for item in items if item[3] != k], names, edges)
        for label, features, phase, fold, session in items:
            if fold != k:
                continue
            e = np.full(phase.size, np.nan)
            X = _matrix(features, names)
            for j, mask in enumerate(_bins(phase, edges)):
                if j and mask.any():
                    e[mask] = fits[j].decision_function(X[mask])
            counted = np.isfinite(e)
            out.append((label, e[counted], phase[counted], session))
    return out


def score(inners: list[list], names, edges) -> dict:
    """Forced accuracy of the fused evidence's sign, mean over 10 ... 100 % and at
    :data:`FRACTIONS` of the moving samples, pooled over ``inners`` (one per outer fold)."""
    from intent.training import evidence_forced_accuracy

    evidence = [e for items in inners for e in fused_evidence(items, names, edges)]
    at = {f: float(np.mean([(np.sum(e[:int(round(f * e.size))]) > 0.0) == (label == "handover")
                            for label, e, *_ in evidence])) for f in FRACTIONS}
    return {"trials": len(evidence), "mean": evidence_forced_accuracy(evidence), **at}


def replayed(inners: list[list], names, edges) -> dict:
    """The stopping rule's nested replay of the fused evidence
    (:func:`stopping_rule_candidates.nested_score` with the default candidates, safe by the
    count as when the sixth phase measured it): inner placements taken for handovers, missed
    handovers, mean decision, HM."""
    from stopping_rule_candidates import DESIGNS, nested_score

    from intent.recognizer import integrated_autocorrelation_time, sprt_thresholds
    from intent.training import TrainingOptions

    options = TrainingOptions()
    upper, wald = sprt_thresholds(options.alpha, options.beta)
    runs = []
    for items in inners:
        evidence = fused_evidence(items, names, edges)
        runs.append({"evidence": evidence, "edges": edges, "priors": options.partner_priors,
                     "tau": max(integrated_autocorrelation_time([e for _, e, *_ in evidence]),
                                1.0),
                     "upper": upper, "wald": wald, "alpha": options.alpha})
    return nested_score(runs, DESIGNS[0])


def main(argv=None) -> int:
    from stopping_rule_candidates import (
        outer_folds,
        print_nested_scores,
        script_parser,
        spawn_pool,
    )

    from intent.training import TrainingOptions

    args = script_parser(__doc__).parse_args(argv)
    start = time.monotonic()
    _, folds, how, trainings = outer_folds(args.dataset)
    edges = TrainingOptions().phase_edges
    with spawn_pool(args.workers) as pool:
        inners = list(pool.map(inner_features, trainings))
        print(f"inner features of {len(folds)} trainings ({how}): "
              f"{sum(map(len, inners))} inner trials ({time.monotonic() - start:.0f} s)",
              flush=True)
        scores = pool.map(score, [inners] * len(SETS), SETS, [edges] * len(SETS))
        print("| features | inner forced accuracy, mean 10 ... 100 % | at 30 / 40 / 50 / 60 % |")
        print("|---|---|---|")
        for names, result in zip(SETS, scores, strict=True):
            at = " / ".join(f"{result[f]:.3f}" for f in FRACTIONS)
            print(f"| {', '.join(names)} | {result['mean']:.4f} | {at} |", flush=True)
        replays = pool.map(replayed, [inners] * len(REPLAYED), REPLAYED,
                           [edges] * len(REPLAYED))
        print()
        print_nested_scores("features, through the stopping rule",
                            ((", ".join(names), result) for names, result
                             in zip(REPLAYED, replays, strict=True)))
    print(f"({time.monotonic() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
