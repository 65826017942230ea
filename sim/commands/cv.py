"""``resonance cv DATASET``: subject-wise cross-validation of ours and the peers, side by side.

Folds (:mod:`sim.data.folds`): by default the dataset's own ``folds.csv`` (``datasets/hhi``
ships the four splits of its published tables), else leave one subject out; ``--folds
subject`` leaves one subject out, ``--folds N`` makes N folds balanced by trials. Folds run in
parallel on local worker processes (``--workers``, default one per core up to the number of
folds), or on a Dask cluster (``--scheduler ADDRESS``); progress goes to stderr.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from sim.commands.arguments import count, seed
from sim.commands.outputs import DIR, FILE, write_json_report

#: Longest part of a fold's model file name that names its held-out subjects (characters):
#: many subjects with long names would pass the file system's 255.
MAX_FOLD_NAME_CHARS = 80


def fold_model_name(index: int, held_out) -> str:
    """The file name of fold ``index``'s (from 0) model under ``-o``: ``fold1_dyad07-dyad08.npz``,
    the held-out subjects made safe for a file name (a subject ``O'Brien/x`` named a folder
    that did not exist) and cut to :data:`MAX_FOLD_NAME_CHARS`; the fold's number keeps two
    names apart."""
    from sim.data.recordings import trial_id_from

    subjects = trial_id_from("-".join(held_out), "")[:MAX_FOLD_NAME_CHARS]
    return f"fold{index + 1}" + (f"_{subjects}" if subjects else "") + ".npz"


def _folds(value: str):
    if value in ("dataset", "subject"):
        return value
    try:
        n_folds = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected 'dataset', 'subject' or a number of folds, got {value!r}") from None
    if n_folds < 2:
        raise argparse.ArgumentTypeError(f"need at least 2 folds, got {n_folds}")
    return n_folds


def _scheduler(value: str) -> str:
    """A Dask scheduler address (``tcp://host:port``, ``inproc://...``, ...), checked before
    any work: the scheme must be one Dask knows, a network address must have a port."""
    try:
        from distributed.comm.addressing import parse_address, parse_host_port
        from distributed.comm.registry import get_backend
    except ImportError:
        raise argparse.ArgumentTypeError(
            "needs dask.distributed (pip install 'motor-resonance[peers]')") from None
    try:
        scheme, location = parse_address(value)
        get_backend(scheme)
        if scheme != "inproc":
            parse_host_port(location)
    except (ValueError, TypeError) as error:
        raise argparse.ArgumentTypeError(
            f"{value!r} is not a Dask scheduler address ({error}); e.g. tcp://host:8786"
        ) from None
    return value


def register(subparsers) -> None:
    from sim.commands.evaluate import add_peers_argument
    from sim.commands.train import add_model_arguments

    parser = subparsers.add_parser(
        "cv", help="subject-wise cross-validation of ours and the peers, side by side")
    parser.add_argument("dataset", type=Path, metavar="DATASET", help="a dataset folder")
    parser.add_argument("--folds", type=_folds, default="dataset", metavar="dataset|subject|N",
                        help="the dataset's folds.csv (default; leave one subject out without "
                             "it), leave one subject out, or N folds balanced by trials")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=count, default=None, metavar="N",
                       help="local worker processes (default: one per core, at most one per "
                            "fold)")
    where.add_argument("--scheduler", type=_scheduler, metavar="ADDRESS",
                       help="run the folds on this Dask scheduler (e.g. tcp://host:8786)")
    parser.add_argument("--seed", type=seed, default=0, help="seed of every fit (default 0)")
    add_model_arguments(parser)
    add_peers_argument(parser, "trained on each fold's training trials")
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the results here")
    parser.add_argument("-o", "--out", type=Path, metavar="DIR",
                        help="keep each fold's model file in this folder")
    parser.set_defaults(run=run, outputs={"json": FILE, "out": DIR})


def _fmt(value, spec=".2f"):
    return "-" if value is None else format(value, spec)


def _ours_row(name: str, s: dict) -> str:
    q = s["decision_fraction_quartiles"]
    quartiles = " / ".join(f"{v:.2f}" for v in q) if q else "-"
    rmse = (f"{s['coupling_rmse_m']['median']:.3f} / {s['coupling_only_rmse_m']['median']:.3f}"
            if s["coupling_rmse_m"] else "-")
    return (f"{name:<26}{s['trials']:>7}{s['accuracy']:>9.2f}"
            f"{_fmt(s['false_handover_rate'], '.3f'):>10}{_fmt(s['missed_handover_rate']):>8}"
            f"{quartiles:>22}{rmse:>19}")


def print_intervals(intervals: dict) -> None:
    """Ours minus each other method, with its subject-bootstrap interval: own accuracy and HM
    (methods that decide on their own), forced accuracy by observed fraction of the motion."""
    from sim.replay.evaluation import FRACTIONS

    others = intervals["ours_minus"]
    if not others:
        return
    print(f"\nours minus each method, {intervals['level']:.0%} interval from "
          f"{intervals['resamples']} resamples of the {intervals['subjects']} held-out subjects:")
    print(f"{'':<18}" + "".join(f"{name:>26}" for name in others))
    rows = [("correct", "accuracy"), ("HM", "hm")] + [
        (f"forced at {f:.0%}", ("accuracy_by_fraction", str(f))) for f in FRACTIONS]
    for title, key in rows:
        cells = []
        for entry in others.values():
            cell = (entry[key[0]][key[1]] if isinstance(key, tuple) else entry.get(key))
            if cell is None or cell["interval"] is None:
                cells.append("-")
            else:
                low, high = cell["interval"]
                cells.append(f"{cell['value']:+.2f} [{low:+.2f}, {high:+.2f}]")
        print(f"{title:<18}" + "".join(f"{c:>26}" for c in cells))


def _specs(args, dataset, folds):
    from sim.commands.evaluate import wanted_peers
    from sim.commands.train import training_options
    from sim.data.recordings import dataset_hash
    from sim.replay.cv import fold_specs
    from sim.replay.peers import PeerOptions
    from sim.version import package_version

    peers = PeerOptions(peers=wanted_peers(args.peers, "cv"))
    # Absolute, as train records it: evaluate finds the peers' training trials from anywhere.
    provenance = {"dataset": str(args.dataset.resolve()),
                  "dataset_sha256": dataset_hash(args.dataset), "version": package_version()}
    return fold_specs(dataset.trials, folds, args.seed,
                      training_options(args),
                      peers if peers.peers else None, provenance)


def _check_folds(dataset, folds) -> None:
    """Every fold's training side can train (:func:`intent.training.training_trials`:
    2 place trials, 2 handovers with a follower), checked before any fold starts."""
    from dynamics.errors import DataError
    from intent.training import training_trials

    for held_out in folds:
        try:
            training_trials([tr for tr in dataset.trials if tr.subject not in held_out])
        except DataError as error:
            raise DataError(f"the fold holding out {', '.join(held_out)}: "
                            + error.reason.replace("the dataset has", "its training side has"),
                            dataset.root, field="subject") from None


class _Stages:
    """Prints a fold's stages on stderr as they are reported (``put((index, label))``)."""

    def __init__(self, folds):
        self.names = {i: "+".join(held_out) for i, held_out in enumerate(folds)}
        self.start = time.perf_counter()

    def put(self, message) -> None:
        index, label = message
        print(f"  fold {self.names[index]}: {label} ({time.perf_counter() - self.start:.0f} s)",
              file=sys.stderr, flush=True)


def _run_local(specs, workers, done):
    import dataclasses
    from concurrent.futures import FIRST_COMPLETED, wait
    from multiprocessing import Manager
    from queue import Empty

    from sim.commands.workers import process_pool
    from sim.replay.cv import run_fold

    stages = _Stages([spec.held_out for spec in specs])
    if workers == 1:
        for spec in specs:
            done(run_fold(dataclasses.replace(spec, messages=stages)))
        return
    with Manager() as manager, process_pool(workers) as pool:
        queue = manager.Queue()
        # Folds side by side on the same cores: one BLAS thread each.
        pending = {pool.submit(run_fold, dataclasses.replace(spec, threads=1, messages=queue))
                   for spec in specs}
        while pending:
            finished, pending = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
            while True:
                try:
                    stages.put(queue.get_nowait())
                except Empty:
                    break
            for future in finished:
                done(future.result())


def _run_dask(specs, address, done):
    from distributed import Client, as_completed

    from sim.replay.cv import run_fold

    with Client(address, timeout="20s") as client:
        futures = client.map(run_fold, specs, pure=False)
        for future in as_completed(futures):
            done(future.result())


def _warn_receding(results, dataset, where) -> None:
    """As ``resonance train`` warns, once for the dataset: the handover trials that some
    fold's training found reaching away from the follower."""
    from sim.commands.train import receding_warning

    receding = sorted({trial for fold in results for trial in fold["receding_handovers"]})
    if receding:
        warning = receding_warning(receding, dataset.trials)
        print(f"resonance cv: warning: {where}: {warning}", file=sys.stderr)


def _warn_uncalibrated(results) -> None:
    """As ``resonance train`` warns: a fold whose training subjects were too few per action
    for a calibration fold runs the textbook SPRT, overconfident for a new partner."""
    from sim.commands.train import CALIBRATION_NEEDS, UNCALIBRATED, UNSAFE_RULE

    for fold in results:
        if not fold["calibration"]["calibrated"]:
            print(f"resonance cv: warning: the fold holding out {', '.join(fold['held_out'])} "
                  f"has no calibration on held-out subjects ({CALIBRATION_NEEDS}): "
                  f"{UNCALIBRATED}", file=sys.stderr)
        elif not fold["calibration"].get("stopping_rule_safe", True):
            print(f"resonance cv: warning: the fold holding out {', '.join(fold['held_out'])} "
                  f"is calibrated, {UNSAFE_RULE}", file=sys.stderr)


def run(args) -> int:
    from dynamics.errors import DataError
    from sim.commands.evaluate import print_summary, warn_frame
    from sim.commands.progress import Progress
    from sim.data.folds import subject_folds
    from sim.data.recordings import read_dataset
    from sim.data.stats import segment_wrist
    from sim.replay.cv import pool_folds

    dataset = read_dataset(args.dataset)
    warn_frame(dataset, "cv")
    folds, how = subject_folds(dataset, args.folds)
    _check_folds(dataset, folds)
    # Every trial's motion is found first: a trial too short to score stops the command
    # before any training, naming its file.
    for trial in dataset.trials:
        segment_wrist(trial)
    specs = _specs(args, dataset, folds)
    if args.scheduler is None:
        workers = args.workers or max(1, min(len(folds), os.cpu_count() or 1))
        where = f"{workers} local worker{'s' if workers > 1 else ''}"
    else:
        where = f"the Dask scheduler at {args.scheduler}"
    peers = specs[0].peers.peers if specs[0].peers else ()
    print(f"resonance cv: {len(folds)} folds ({how}), ours beside "
          f"{', '.join(('nearest_end_point',) + peers)}, on {where}", file=sys.stderr)
    progress = Progress(len(folds), "fold")
    results = []

    def done(fold):
        results.append(fold)
        progress.step(f"{'+'.join(fold['held_out'])} (accuracy "
                      f"{fold['summary']['accuracy']:.2f})")

    if args.scheduler is None:
        _run_local(specs, workers, done)
    else:
        try:
            _run_dask(specs, args.scheduler, done)
        except OSError as error:
            raise DataError(f"cannot reach the Dask scheduler at {args.scheduler}: {error}",
                            field="scheduler") from None
    results.sort(key=lambda fold: fold["index"])
    _warn_receding(results, dataset, args.dataset)
    _warn_uncalibrated(results)
    pooled = pool_folds(results)
    print(f"\n{'held out':<26}{'trials':>7}{'correct':>9}{'false h.':>10}{'missed':>8}"
          f"{'decision q25/q50/q75':>22}{'RMSE gated/thr. m':>19}")
    for fold in results:
        print(_ours_row(", ".join(fold["held_out"]), fold["summary"]))
    print(_ours_row(f"all {pooled['trials']} trials", pooled["summary"]))
    print(f"\npooled over the {len(results)} folds:")
    print_summary({**pooled["summary"], "methods": pooled["methods"]})
    print_intervals(pooled["intervals"])
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        for fold in results:
            path = args.out / fold_model_name(fold["index"], fold["held_out"])
            path.write_bytes(fold["model"])
            print(f"wrote {path}", file=sys.stderr)
    if args.json is not None:
        from sim.commands.train import training_options

        report = {"folds": [{k: v for k, v in fold.items() if k not in ("model", "forced",
                                                                         "baseline")}
                            for fold in results],
                  "pooled": pooled,
                  "settings": {"folds": how, "held_out": [list(f) for f in folds],
                               "seed": args.seed, "components": args.components,
                               "coupling": args.coupling,
                               "fit_gain": training_options(args).gain_fitted,
                               "adapt": args.adapt, "safety": args.safety,
                               "peers": list(peers)}}
        write_json_report(args.json, report)
    return 0
