"""Subject-wise cross-validation of the handover model and its peers (``resonance cv``).

Each fold trains our model (:func:`intent.training.train_handover_model`, seeded as
``resonance train --seed`` is) and the peers (:func:`sim.replay.peers.fit_peers`) on the trials
of the subjects it does not hold out, and evaluates every method on the held-out subjects'
trials, each subject's as one session (:func:`sim.replay.evaluation.evaluate_trials`,
:func:`sim.replay.compare.method_records`).
:func:`run_fold` is a plain function of picklable values, so that folds run in worker
processes or on a Dask cluster alike; :func:`pool_folds` pools the held-out trials of every
fold into the same summaries.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from intent.training import TrainingOptions, stopping_rule_safe
from sim.replay.peers import PeerOptions

__all__ = ["FoldSpec", "fold_specs", "run_fold", "pool_folds"]


@dataclass(frozen=True, eq=False)
class FoldSpec:
    """One fold: who is held out, the trials on each side, and how to train.

    Attributes
    ----------
    index : int
        Position of the fold (from 0).
    held_out : tuple of str
        The held-out subjects.
    train, test : tuple of Trial
    seed : int
        Seed of our model's fits (``numpy.random.default_rng(seed)``) and of the peers'
        (``default_rng([seed, 1])``).
    training : TrainingOptions
    peers : PeerOptions or None
        None: no peers.
    provenance : dict
        Stored in the fold's model file.
    threads : int or None
        BLAS threads of this fold (None: the library's default); 1 when folds run side by
        side on the same cores.
    messages : object or None
        Where the fold reports its stages: anything with ``put((index, label))`` (e.g. a
        ``multiprocessing.Manager().Queue()``); None: silent.
    """

    index: int
    held_out: tuple
    train: tuple
    test: tuple
    seed: int = 0
    training: TrainingOptions = field(default_factory=TrainingOptions)
    peers: PeerOptions | None = field(default_factory=PeerOptions)
    provenance: dict = field(default_factory=dict)
    threads: int | None = None
    messages: object = None


def fold_specs(trials, folds, seed: int = 0, training: TrainingOptions | None = None,
               peers: PeerOptions | None = None, provenance=None) -> list[FoldSpec]:
    """One :class:`FoldSpec` per fold of ``folds`` (tuples of held-out subjects): the trials of
    the held-out subjects on the test side, every other trial on the training side."""
    specs = []
    for index, held_out in enumerate(folds):
        held = set(held_out)
        specs.append(FoldSpec(
            index, tuple(held_out), tuple(tr for tr in trials if tr.subject not in held),
            tuple(tr for tr in trials if tr.subject in held), seed,
            training or TrainingOptions(), peers, dict(provenance or {})))
    return specs


def _model_bytes(model) -> bytes:
    """The model file's bytes (a fold may run on another machine: the caller writes them)."""
    from intent.bundle import save_handover_model

    with tempfile.TemporaryDirectory() as folder:
        return save_handover_model(Path(folder) / "model.npz", model).read_bytes()


def _run_fold(spec: FoldSpec) -> dict:
    from intent.training import train_handover_model
    from sim.data.stats import segment_wrist
    from sim.replay.compare import method_records, summarise_methods
    from sim.replay.evaluation import evaluate_trials, summarise_evaluation
    from sim.replay.peers import fit_peers

    def report(label: str) -> None:
        if spec.messages is not None:
            spec.messages.put((spec.index, label))

    provenance = {**spec.provenance, "holdout_subjects": list(spec.held_out),
                  "trials": len(spec.train), "seed": spec.seed}
    model, training = train_handover_model(spec.train, np.random.default_rng(spec.seed),
                                           spec.training, provenance, progress=report)
    peers, peer_summary = {}, {}
    if spec.peers is not None and spec.peers.peers:
        segments = [segment_wrist(trial)[0] for trial in spec.train]
        peers, peer_summary = fit_peers(spec.train, segments, model.kalman,
                                        model.gate.moving_speed, spec.peers,
                                        np.random.default_rng([spec.seed, 1]), report)
    segments = [segment_wrist(trial)[0] for trial in spec.test]
    results = evaluate_trials(model, spec.test, segments)
    records = method_records(spec.test, segments, results, model, peers)
    return {"index": spec.index, "held_out": list(spec.held_out),
            "summary": summarise_evaluation(results),
            "methods": summarise_methods(records),
            "peers": peer_summary,
            "calibration": {**{k: training["calibration"][k]
                               for k in ("tau", "evidence_scale", "upper", "lower",
                                         "handover_min_phase", "forced_readout",
                                         "partner_prior")},
                            # False: too few subjects per action for a calibration fold (the
                            # textbook SPRT, as resonance train warns).
                            "calibrated": bool(training["calibration"]["folds"]),
                            "stopping_rule_safe": stopping_rule_safe(
                                training["calibration"])},
            "receding_handovers": [r["trial"] for r in training["receding_handovers"]],
            "trials": [{**record, **result.json} for record, result
                       in zip(records, results, strict=True)],
            "forced": [{str(f): d for f, d in result.forced.items()} for result in results],
            "baseline": [{str(f): d for f, d in result.baseline.items()} for result in results],
            "model": _model_bytes(model)}


def run_fold(spec: FoldSpec) -> dict:
    """Train and evaluate one fold.

    Returns
    -------
    dict
        ``index``, ``held_out``, ``summary`` (ours, as ``resonance evaluate`` summarises it),
        ``methods`` (:func:`sim.replay.compare.summarise_methods`), ``peers`` (the peers'
        chosen settings), ``calibration`` (ours: tau, evidence scale, thresholds), ``trials``
        (one record per held-out trial, every method's decisions), ``forced`` and
        ``baseline`` (ours' and the nearest end point's forced decisions per trial) and
        ``model`` (the bytes of the fold's model file).
    """
    if spec.threads is None:
        return _run_fold(spec)
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=spec.threads):
        return _run_fold(spec)


def pool_folds(folds: list[dict]) -> dict:
    """The pooled summaries over every fold's held-out trials: ``{"trials", "summary",
    "methods", "intervals"}`` (ours' evaluation summary and every method's, as per fold, and
    their subject-bootstrap intervals, :func:`sim.replay.intervals.subject_intervals`)."""
    from sim.replay.compare import summarise_methods
    from sim.replay.evaluation import FRACTIONS, TrialResult, summarise_evaluation
    from sim.replay.intervals import subject_intervals

    keys = list(FRACTIONS)
    results, records = [], []
    for fold in folds:
        for trial, forced, baseline in zip(fold["trials"], fold["forced"], fold["baseline"],
                                           strict=True):
            ours = {k: v for k, v in trial.items() if k != "methods"}
            results.append(TrialResult(ours, {f: forced[str(f)] for f in keys},
                                       {f: baseline[str(f)] for f in keys}, None))
            records.append(trial)
    return {"trials": len(records), "summary": summarise_evaluation(results),
            "methods": summarise_methods(records), "intervals": subject_intervals(records)}
