"""Candidate sets of the stopping rule compared on training subjects only (issue 12, fifth
phase): the table of docs/recognition.md, for a lab that wants to widen or narrow
``TrainingOptions.lower_candidates`` and ``handover_min_phases`` on its own recordings.

For each of the dataset's folds (``folds.csv``), the default training on its training
subjects is run and the cross-fitted inner evidence its calibration chooses the stopping rule
on is kept (before the adaptation to the partner; training does not store it, so it is taken
from the call to :func:`intent.training.choose_partner_prior`). Each design (a set of place
thresholds and waits, and whether the partner prior is chosen with the stopping rule) is then
scored by a nested replay on that evidence alone: for each training subject, the adaptation
and the stopping rule are chosen on the other training subjects' inner evidence as training
chooses them, and replayed on that subject's trials, adapting over them in the order recorded
(:func:`intent.training.held_out_sprt`); the counts are pooled over every training subject of
every outer fold. No outer held-out trial is read. Prints a Markdown table:

    PYTHONPATH=. python tests/stopping_rule_candidates.py [DATASET] [--workers N]
        [--designs I ...]
"""

from __future__ import annotations

import argparse
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: The fourth phase's candidates (the defaults).
FOURTH_PHASE_LOWERS = (-2.0, -1.0, -0.5)
FOURTH_PHASE_WAITS = (0.1, 0.2, 0.3, 0.4, 0.5)
FINER_WAITS = (0.1, 0.2, 0.3, 0.35, 0.4, 0.45, 0.5)
#: The fifth phase's, measured and not adopted.
WIDER_LOWERS = FOURTH_PHASE_LOWERS + (-0.25, -0.125)
WIDER_WAITS = FINER_WAITS + (0.55, 0.6)


@dataclass(frozen=True)
class Design:
    """Place thresholds and waits offered besides Wald's and 0 (``TrainingOptions``'s
    ``lower_candidates`` and ``handover_min_phases``), the half-octave steps the chosen scale
    is lowered by (``scale_backoff``), whether the partner prior is chosen jointly with
    the stopping rule (by inner HM) instead of before it, and what makes a rule safe
    (``stopping_safety``; the fifth phase's rows were measured safe by the count)."""

    name: str
    lowers: tuple
    waits: tuple
    backoff: int = 0
    joint_prior: bool = False
    safety: str = "count"


DESIGNS = (
    Design("-2, -1, -0.5; 0 ... 0.5, safe by the count (the fourth phase's default)",
           FOURTH_PHASE_LOWERS, FOURTH_PHASE_WAITS),
    Design("the same, safe also by the predicted risk for a new partner (the default)",
           FOURTH_PHASE_LOWERS, FOURTH_PHASE_WAITS, safety="partner"),
    Design("the same, the scale backed off one half-octave", FOURTH_PHASE_LOWERS,
           FOURTH_PHASE_WAITS, backoff=1),
    Design("the same, the partner prior chosen jointly with the stopping rule",
           FOURTH_PHASE_LOWERS, FOURTH_PHASE_WAITS, joint_prior=True),
    Design("-2 ... -0.25; 0 ... 0.5", FOURTH_PHASE_LOWERS + (-0.25,), FOURTH_PHASE_WAITS),
    Design("-2 ... -0.5; 0 ... 0.3, 0.35, ..., 0.5", FOURTH_PHASE_LOWERS, FINER_WAITS),
    Design("-2 ... -0.5; 0 ... 0.3, 0.35, ..., 0.6", FOURTH_PHASE_LOWERS,
           FINER_WAITS + (0.55, 0.6)),
    Design("-2 ... -0.25; 0 ... 0.3, 0.35, ..., 0.5", FOURTH_PHASE_LOWERS + (-0.25,),
           FINER_WAITS),
    Design("-2 ... -0.25; 0 ... 0.6", FOURTH_PHASE_LOWERS + (-0.25,), FINER_WAITS + (0.55, 0.6)),
    Design("-2 ... -0.125; 0 ... 0.6", WIDER_LOWERS, WIDER_WAITS),
    Design("the same, the scale backed off one half-octave (fifth phase)",
           WIDER_LOWERS, WIDER_WAITS, backoff=1),
    Design("-2 ... -0.125; 0 ... 0.7", WIDER_LOWERS, WIDER_WAITS + (0.65, 0.7)),
    Design("-2 ... -0.0625; 0 ... 0.6", WIDER_LOWERS + (-0.0625,), WIDER_WAITS),
    Design("-2 ... -0.125; 0 ... 0.6, safe also by the predicted risk (eighth phase)",
           WIDER_LOWERS, WIDER_WAITS, safety="partner"),
    Design("-2 ... -0.25; 0 ... 0.6, safe also by the predicted risk",
           FOURTH_PHASE_LOWERS + (-0.25,), FINER_WAITS + (0.55, 0.6), safety="partner"),
    Design("-0.5; 0 ... 0.5, safe also by the predicted risk (fewer candidates, tenth phase)",
           (-0.5,), FOURTH_PHASE_WAITS, safety="partner"),
    Design("-1, -0.5; 0, 0.3, 0.4, 0.5, safe also by the predicted risk (tenth phase)",
           (-1.0, -0.5), (0.3, 0.4, 0.5), safety="partner"),
)


def inner_evidence(train_trials, seed: int = 0) -> dict:
    """The default training's cross-fitted inner evidence on ``train_trials`` (``[(label, e
    (n,), phase (n,), (subject, order))]``, before any adaptation), with its bin
    edges, prior candidates, ``tau``, handover threshold, Wald's place threshold and alpha."""
    import intent.training as training

    kept = {}
    choose_prior, choose_rule = training.choose_partner_prior, training.choose_stopping_rule

    def keep_evidence(evidence, edges, priors):
        kept.update(evidence=evidence, edges=edges, priors=tuple(priors))
        return choose_prior(evidence, edges, priors)

    def keep_rule(evidence, tau, upper, lowers, alpha, *args, **kwargs):
        kept.update(tau=tau, upper=upper, wald=lowers[0], alpha=alpha)
        return choose_rule(evidence, tau, upper, lowers, alpha, *args, **kwargs)

    training.choose_partner_prior, training.choose_stopping_rule = keep_evidence, keep_rule
    try:
        training.train_handover_model(train_trials, np.random.default_rng(seed))
    finally:
        training.choose_partner_prior, training.choose_stopping_rule = choose_prior, choose_rule
    return kept


def _chosen(train, inner: dict, design: Design):
    """The partner prior and stopping rule ``(scale, lower, wait)`` training would choose on
    ``train`` (a subset of the inner evidence) with the candidates of ``design``."""
    from intent.partner import adapted_evidence
    from intent.training import backed_off_scale, choose_partner_prior, choose_stopping_rule

    lowers = (inner["wald"], *design.lowers)
    waits = (0.0, *design.waits)
    priors = ([None, *inner["priors"]] if design.joint_prior
              else [choose_partner_prior(train, inner["edges"], inner["priors"])[0]])
    best = None
    for prior in priors:
        adapted = adapted_evidence(train, inner["edges"], prior)
        scale, lower, wait, replays = choose_stopping_rule(
            adapted, inner["tau"], inner["upper"], lowers, inner["alpha"], waits,
            safety=design.safety)
        replay = next(r for r in replays
                      if (r["scale"], r["lower"], r["min_phase"]) == (scale, lower, wait))
        scale = backed_off_scale(scale, inner["tau"], design.backoff)
        # A prior none of whose rules is safe only stands if no prior has a safe one.
        key = (replay["false_handover"] <= inner["alpha"], replay["hm"])
        if best is None or key > best[0]:
            best = (key, prior, (scale, lower, wait))
    return best[1], best[2]


def nested_score(inners: list[dict], design: Design) -> dict:
    """Inner placements taken for handovers, missed handovers, the mean decision (fraction of
    the moving samples) and HM of ``design``, each training subject's trials replayed with
    the rule chosen on the other subjects', pooled."""
    from intent.partner import adapted_evidence
    from intent.training import harmonic_mean, held_out_sprt

    false = missed = trials = 0
    decided, decisions = 0, 0.0
    for inner in inners:
        evidence = inner["evidence"]
        for subject in sorted({item[3][0] for item in evidence}):
            train = [item for item in evidence if item[3][0] != subject]
            test = [item for item in evidence if item[3][0] == subject]
            prior, (scale, lower, wait) = _chosen(train, inner, design)
            replay = held_out_sprt(adapted_evidence(test, inner["edges"], prior), scale,
                                   inner["upper"], lower, wait)
            places = sum(item[0] == "place" for item in test)
            false += round(replay["false_handover"] * places)
            missed += round(replay["missed_handover"] * (len(test) - places))
            trials += len(test)
            with_samples = sum(item[1].size > 0 for item in test)
            decided += with_samples
            decisions += replay["mean_decision"] * with_samples
    accuracy = 1.0 - (false + missed) / trials
    mean_decision = decisions / decided
    return {"trials": trials, "false": false, "missed": missed, "mean_decision": mean_decision,
            "hm": harmonic_mean(accuracy, mean_decision)}


def print_nested_scores(label: str, rows) -> None:
    """A Markdown table of :func:`nested_score` results: ``rows`` are ``(name, score)``, the
    first column headed ``label``."""
    print(f"| {label} | inner placements taken for handovers | inner missed | "
          "inner mean decision | inner HM |")
    print("|---|---|---|---|---|")
    for name, score in rows:
        print(f"| {name} | {score['false']} | {score['missed']} | "
              f"{score['mean_decision']:.3f} | {score['hm']:.3f} |", flush=True)


def script_parser(doc: str) -> argparse.ArgumentParser:
    """The arguments these measurement scripts share: ``DATASET`` (default the shipped one)
    and ``--workers``; ``doc``, the script's docstring."""
    from sim.commands.demo import SHIPPED_DATASET

    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("dataset", type=Path, nargs="?", default=SHIPPED_DATASET)
    parser.add_argument("--workers", type=int, default=2)
    return parser


def outer_folds(path: Path):
    """The dataset at ``path``, its folds (``folds.csv``, as ``resonance cv`` makes them),
    how they were made, and each fold's training trials."""
    from sim.data.folds import subject_folds
    from sim.data.recordings import read_dataset

    dataset = read_dataset(path)
    folds, how = subject_folds(dataset)
    trainings = [[tr for tr in dataset.trials if tr.subject not in set(held)] for held in folds]
    return dataset, folds, how, trainings


def spawn_pool(workers: int) -> ProcessPoolExecutor:
    """Worker processes started fresh (spawn), at least one."""
    return ProcessPoolExecutor(max(workers, 1), mp_context=multiprocessing.get_context("spawn"))


def main(argv=None) -> int:
    parser = script_parser(__doc__)
    parser.add_argument("--designs", type=int, nargs="+", metavar="I",
                        help="only these rows of the table (from 0; default: all)")
    args = parser.parse_args(argv)
    designs = [DESIGNS[i] for i in args.designs] if args.designs else list(DESIGNS)
    start = time.monotonic()
    _, folds, how, trainings = outer_folds(args.dataset)
    with spawn_pool(args.workers) as pool:
        inners = list(pool.map(inner_evidence, trainings))
        print(f"inner evidence of {len(folds)} trainings ({how}): "
              f"{sum(len(inner['evidence']) for inner in inners)} inner trial replays "
              f"({time.monotonic() - start:.0f} s)", flush=True)
        scores = pool.map(nested_score, [inners] * len(designs), designs)
        print_nested_scores("candidate sets (place thresholds; waits)",
                            ((design.name, score) for design, score
                             in zip(designs, scores, strict=True)))
    print(f"({time.monotonic() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
