"""``resonance train DATASET -o MODEL``: fit the handover model bundle, and ``export-cds``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sim.commands.arguments import count, seed
from sim.commands.outputs import DIR, FILE


def add_model_arguments(parser) -> None:
    """``--components``, ``--coupling``, ``--fit-gain``, ``--adapt`` and ``--safety``, as
    ``train`` and ``cv`` take them (:func:`training_options` reads them)."""
    parser.add_argument("--components", type=count, default=None, metavar="K",
                        help="K of every SEDS model (default: BIC)")
    parser.add_argument("--coupling", choices=("meeting", "paper"), default="meeting",
                        help="the follower's coupling: the meeting coupling (default, the more "
                             "accurate) or the paper's (Psi = proximity and height of the "
                             "leader's hand about the handover point, alpha = beta = 1)")
    parser.add_argument("--fit-gain", action=argparse.BooleanOptionalAction, default=None,
                        help="choose the coupling's speed gain alpha on the training handovers "
                             "(default: yes for the meeting coupling, no for the paper's)")
    parser.add_argument("--adapt", action=argparse.BooleanOptionalAction, default=True,
                        help="let the model adapt its evidence to each partner over a session "
                             "if, on the training subjects, that tells the actions apart "
                             "better (default); --no-adapt: every movement is read as a new "
                             "partner's")
    parser.add_argument("--safety", choices=("partner", "count"), default="partner",
                        help="what makes a stopping rule safe on the training subjects' "
                             "held-out evidence: no placement taken for a handover and a "
                             "predicted risk for a new partner at alpha's per-partner "
                             "equivalent (default), or the count alone (models before it)")


def training_options(args):
    """The :class:`intent.training.TrainingOptions` of :func:`add_model_arguments`' flags."""
    from intent.training import TrainingOptions

    return TrainingOptions(n_components=args.components, coupling=args.coupling,
                           fit_gain=args.fit_gain, stopping_safety=args.safety,
                           **({} if args.adapt else {"partner_priors": ()}))


#: Why a model can be trained without calibration folds, and what it then lacks (the summary
#: and the warning say both).
CALIBRATION_NEEDS = ("it needs each action from at least 2 subjects, split so that every "
                     "fold trains on both")
UNCALIBRATED = "the recognizer is the textbook SPRT, overconfident for a new partner"
#: What ``train`` and ``cv`` say of a stopping rule chosen with none of the candidates safe.
UNSAFE_RULE = ("but no candidate stopping rule was safe on the held-out training subjects "
               "(each took placements for handovers, or its predicted risk for a new partner "
               "was above alpha's): the least risky was taken, and placements may be taken for "
               "handovers (record more partners, or more placements of each)")


def receding_warning(receding: list[str], trials) -> str:
    """The warning for handover trials whose leader's main motion moves away from the follower
    (:func:`intent.training.receding_handovers`' trial ids, among ``trials``)."""
    with_follower = sum(1 for trial in trials
                        if trial.label == "handover" and trial.follower is not None)
    listed = ", ".join(receding[:5]) + (f" and {len(receding) - 5} more (all in the model's "
                                        "training_summary.receding_handovers)"
                                        if len(receding) > 5 else "")
    return (f"in {len(receding)} of {with_follower} handover trials with follower data "
            f"({listed}) the leader's main motion ends farther from the follower than it "
            f"starts: it is learned as the reach, so the handover point is wrong; a recording "
            f"that goes on after the exchange (the giver's retraction) should end at it, as "
            f"`resonance dataset import kth` cuts it without --whole")


def _too_few_performers(dataset) -> str:
    """Which action too few of the dataset's subjects perform for a calibration fold
    (``place trials of dyad01 only``), for the warning of a model trained without one."""
    from sim.data.recordings import LABELS

    short = []
    for label in LABELS:
        names = sorted({trial.subject for trial in dataset.with_label(label)})
        if len(names) < 2:
            short.append(f"{label} trials of {', '.join(names)} only")
    return "; ".join(short) or "no split of its subjects keeps both actions in every fold"


def _safety_note(calibration: dict) -> str:
    """What made the chosen stopping rule safe, for the summary's calibration line, or that
    none was (every candidate took an inner placement for a handover, or a new partner's
    predicted risk was above alpha's: the least risky was taken, a warning)."""
    from intent.training import stopping_rule_safe

    replays = calibration.get("held_out_replays", [])
    if not stopping_rule_safe(calibration):
        return f", {UNSAFE_RULE}"
    if any(r.get("partner_risk") is not None for r in replays):
        return ", safe also by the predicted risk for a new partner"
    if calibration.get("stopping_safety") == "partner":
        return ", safe by the count (too few partners to predict a new one's risk)"
    return ""


def register(subparsers) -> None:
    parser = subparsers.add_parser("train", help="fit the handover model bundle to a dataset")
    parser.add_argument("dataset", type=Path, metavar="DATASET", help="a dataset folder")
    parser.add_argument("-o", "--out", type=Path, required=True, metavar="MODEL",
                        help="the model file to write (.npz)")
    parser.add_argument("--seed", type=seed, default=0, help="seed of every fit (default 0)")
    parser.add_argument("--holdout", nargs="+", default=(), metavar="SUBJECT",
                        help="subjects left out of training (for a held-out evaluation)")
    add_model_arguments(parser)
    parser.add_argument("--workers", type=count, default=None, metavar="N",
                        help="processes the fits run in (default: one per core; 1: this "
                             "process only); the model is the same for any N")
    parser.set_defaults(run=run_train, outputs={"out": FILE})

    export = subparsers.add_parser(
        "export-cds", help="write a model in EPFL's coupled-dynamical-systems text layout")
    export.add_argument("model", type=Path, metavar="MODEL", help="a trained model file")
    export.add_argument("-o", "--out", type=Path, required=True, metavar="DIR",
                        help="folder for the text files (masterGMM.txt, slaveGMM.txt, "
                             "cplGMM.txt or meetingGMM.txt, frames.json)")
    export.set_defaults(run=run_export, outputs={"out": DIR})


def print_summary(summary: dict, workers: int = 1) -> None:
    """The training summary as a table (what ``resonance train`` and the demo print); the fits
    ran in ``workers`` processes."""
    import numpy as np

    print(f"{'model':<17}{'K':>3}{'samples':>9}{'objective':>12}{'max eig':>10}{'BIC s':>7}"
          f"{'fit s':>7}")
    for name, m in summary["models"].items():
        objective = m.get("objective", m.get("log_likelihood"))
        eig = "-" if m["max_sym_eig"] is None else f"{m['max_sym_eig']:.3f}"
        bic = "-" if m.get("bic_s") is None else f"{m['bic_s']:.2f}"
        print(f"{name:<17}{m['K']:>3}{m['samples']:>9}{objective:>12.4g}{eig:>10}{bic:>7}"
              f"{m['fit_s']:>7.2f}")
    k, c = summary["kalman"], summary["calibration"]
    print(f"Kalman: accel_sd {k['accel_sd']:.3g} m/s^2/sqrt(s), measurement_sd "
          f"{1e3 * k['measurement_sd']:.2f} mm")
    print(f"recognizer: tau {c['tau']:.1f} samples, evidence scale {c['evidence_scale']:.3f}, "
          f"covariance inflation handover {c['handover_covariance_inflation']:g} / place "
          f"{c['place_covariance_inflation']:g}, thresholds {c['lower']:.2f} / {c['upper']:.2f}, "
          f"handover decided from {c['handover_min_phase']:.0%} of the reach, "
          f"moving above {c['moving_speed']:.3f} m/s, forced readout {c['forced_readout']}, "
          + ("no adaptation to the partner" if c.get("partner_prior") is None else
             f"adapting to the partner with a prior of {c['partner_prior']:g} movements"))
    folds = c.get("fold_settings", [])
    if folds:
        speeds = [f["moving_speed"] for f in folds]
        print(f"calibration: {len(folds)} subject-wise folds, each trained on its own subjects "
              f"only (moving speed {min(speeds):.3f}-{max(speeds):.3f} m/s, K "
              + ", ".join(f"{f['K']['handover']}/{f['K']['place']}" for f in folds)
              + "); scale, place threshold and wait chosen on "
              + ("cross-fitted" if c.get("cross_fitted") else "in-sample") + " evidence"
              + _safety_note(c))
    else:
        print(f"calibration: none ({CALIBRATION_NEEDS}): {UNCALIBRATED}")
    edges = c["phase_edges"]
    print("evidence by part of the handover reach (gain, offset nats): " + ", ".join(
        f"{lo:.0%}-{hi:.0%} {g:.2f} {b:+.2f}" for lo, hi, g, b in zip(
            edges[:-1], edges[1:], c["phase_gains"], c["phase_offsets"], strict=True)))
    coupling = summary["models"]["coupling"]
    rmse = coupling["training_rmse_by_alpha"][f"{coupling['alpha']:g}"]
    gain = (f"alpha {coupling['alpha']:g}" + (" (fitted)" if coupling["fit_gain"] else "")
            + f", beta {coupling['beta']:g}")
    if coupling["kind"] == "meeting":
        print(f"meeting coupling: grip offset {np.round(coupling['offset_m'], 3).tolist()} m, "
              f"{gain} (rollout RMSE on the training handovers {100 * rmse:.1f} cm)")
    else:
        print(f"paper's coupling: E[x_F | proximity, height of the leader's hand about the "
              f"handover point], {gain} (rollout RMSE on the training handovers "
              f"{100 * rmse:.1f} cm)")
    print("(objective: SEDS objective value in scaled units, or the coupling GMM's total "
          "log-likelihood; fit s: each SEDS fit in its own process, the coupling GMM's with its "
          "BIC)")
    print(f"\n{'training stage':<36}{'wall s':>8}")
    for stage, seconds in summary["stages_s"].items():
        print(f"{stage:<36}{seconds:>8.1f}")
    where = f"{workers} worker processes" if workers > 1 else "one process"
    print(f"{'total':<36}{summary['total_s']:>8.1f}  (fits in {where})")


def run_train(args) -> int:
    import numpy as np

    from dynamics.errors import DataError
    from intent.bundle import save_handover_model
    from intent.training import stopping_rule_safe, train_handover_model
    from sim.commands.evaluate import warn_frame
    from sim.commands.workers import available_cores, worker_pool
    from sim.data.recordings import dataset_hash, read_dataset, split_by_subject
    from sim.version import package_version

    workers = args.workers or available_cores()
    # The workers start while the dataset is read.
    with worker_pool(workers) as pool:
        try:
            dataset = read_dataset(args.dataset)
            warn_frame(dataset, "train")
            if args.holdout:
                dataset, _ = split_by_subject(dataset, list(args.holdout))
            # Absolute: evaluate finds the training trials (for the peers) from any folder.
            provenance = {"dataset": str(args.dataset.resolve()),
                          "dataset_sha256": dataset_hash(args.dataset),
                          "holdout_subjects": list(args.holdout), "trials": len(dataset),
                          "seed": args.seed, "version": package_version(), "workers": workers}
            model, summary = train_handover_model(
                dataset.trials, np.random.default_rng(args.seed),
                training_options(args), provenance,
                progress=lambda label: print(f"  done: {label}", file=sys.stderr, flush=True),
                executor=pool)
        except DataError as error:
            # An error of the dataset as a whole (too few trials of a label, every subject
            # held out) names no file: it is the dataset folder's.
            if error.path is not None:
                raise
            raise DataError(error.reason, args.dataset, error.line, error.field) from None
    path = save_handover_model(args.out, model)
    receding = [record["trial"] for record in summary["receding_handovers"]]
    if receding:
        warning = receding_warning(receding, dataset.trials)
        print(f"resonance train: warning: {args.dataset}: {warning}", file=sys.stderr)
    if not stopping_rule_safe(summary["calibration"]):
        print(f"resonance train: warning: {args.dataset}: calibrated, {UNSAFE_RULE}",
              file=sys.stderr)
    if not summary["calibration"]["folds"]:
        print(f"resonance train: warning: {args.dataset}: {_too_few_performers(dataset)}; no "
              f"calibration on held-out subjects ({CALIBRATION_NEEDS}): {UNCALIBRATED}",
              file=sys.stderr)
    print_summary(summary, workers)
    print(f"wrote {path}")
    return 0


def run_export(args) -> int:
    from dynamics.errors import DataError
    from intent.bundle import load_handover_model
    from intent.export import COUPLING_FILES, cds_text_files, export_note
    from sim.data.staging import StagedWrites

    model = load_handover_model(args.model)
    files = cds_text_files(model)
    args.out.mkdir(parents=True, exist_ok=True)
    for name in files:
        if (args.out / name).is_dir():
            # Found before anything is written: the export is all or nothing.
            raise DataError("is a folder: the export would write a file here", args.out / name)
    # Staged and moved in together (a failed export leaves an earlier one whole, not mixed
    # with this model's files); a link at a name is replaced, not the file it points to (a
    # link to the model itself overwrote it).
    with StagedWrites() as staged:
        for name, text in files.items():
            staged.write(args.out / name, text)
    for name in files:
        print(args.out / name)
    # The coupling file of an earlier export of the other coupling would be read beside this
    # model's DS by a robot stack: removed, not left next to them.
    for name in sorted(set(COUPLING_FILES) - set(files)):
        if (args.out / name).is_file():
            (args.out / name).unlink()
            print(f"resonance export-cds: removed {args.out / name} of an earlier export",
                  file=sys.stderr)
    if export_note(model) is not None:
        print(f"resonance export-cds: {export_note(model)}", file=sys.stderr)
    return 0
