"""``resonance evaluate MODEL DATASET [--json FILE]``: stream every trial through the pipeline,
with the peers beside ours (trained on the model's own training trials, which its provenance
names: the dataset, its content hash and the subjects held out). Trials of the model's own
training subjects are still scored, with a warning naming the held-out subjects."""

from __future__ import annotations

import sys
from pathlib import Path

from sim.commands.outputs import FILE, write_json_report
from sim.replay.peers import PEERS


def register(subparsers) -> None:
    parser = subparsers.add_parser("evaluate", help="stream every trial through the pipeline")
    parser.add_argument("model", type=Path, metavar="MODEL", help="a trained model file")
    parser.add_argument("dataset", type=Path, metavar="DATASET", help="a dataset folder")
    parser.add_argument("--subjects", nargs="+", metavar="SUBJECT",
                        help="only these subjects' trials (e.g. those held out of training)")
    add_peers_argument(parser, "trained on the model's training trials")
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the results here")
    parser.set_defaults(run=run, outputs={"json": FILE})


def add_peers_argument(parser, trained_on: str) -> None:
    """``--peers [PEER ...]``: which peers run beside ours (default: every installed one)."""
    parser.add_argument("--peers", nargs="*", choices=tuple(PEERS), default=None,
                        metavar="PEER", help=f"peers to run beside ours, {trained_on} "
                                             f"(default: every installed one of "
                                             f"{', '.join(PEERS)}; none without a name)")


def wanted_peers(requested, command: str) -> tuple:
    """The peers to run: ``requested`` (None: all), less those whose package is missing (each
    said on stderr)."""
    from sim.replay.peers import peer_dependencies_missing

    missing = peer_dependencies_missing()
    wanted = tuple(PEERS) if requested is None else tuple(requested)
    for name in wanted:
        if name in missing:
            print(f"resonance {command}: peer {name} left out: the package {missing[name]} is "
                  f"not installed (pip install 'motor-resonance[peers]')", file=sys.stderr)
    return tuple(name for name in wanted if name not in missing)


def model_trials(model):
    """The model's training trials and the trials it held out, as its provenance names them
    (its training trials twice when it held none out), or ``(None, None, reason)``."""
    from sim.data.recordings import dataset_hash, read_dataset, split_by_subject

    provenance = model.provenance
    root = provenance.get("dataset")
    if not root or not Path(root).is_dir():
        return None, None, f"the model's training dataset {root!r} is not here"
    if dataset_hash(root) != provenance.get("dataset_sha256"):
        return None, None, (f"{root} is not the dataset the model was trained on (its hash "
                            "differs)")
    dataset = read_dataset(root)
    holdout = list(provenance.get("holdout_subjects", []))
    if not holdout:
        return dataset.trials, dataset.trials, None
    train, test = split_by_subject(dataset, holdout)
    return train.trials, test.trials, None


def warn_training_trials(model, root: Path, trials) -> None:
    """One warning line on stderr when ``trials`` include the model's own training trials
    (their fingerprints in its provenance, :mod:`intent.provenance`, wherever they are read
    from; for a model trained before those were kept: ``root`` is its training dataset, the
    content hash its provenance names, and some trials are of subjects it did not hold
    out); the line says how many and which subjects to give ``--subjects`` for a held-out
    score."""
    from intent.provenance import training_trials_among
    from sim.data.recordings import dataset_hash

    provenance = model.provenance
    holdout = list(provenance.get("holdout_subjects", []))
    seen = training_trials_among(provenance, trials)
    if seen is None:
        if dataset_hash(root) != provenance.get("dataset_sha256"):
            return
        seen = sum(trial.subject not in holdout for trial in trials)
    if not seen:
        return
    advice = (f"for a held-out score give --subjects {' '.join(holdout)}" if holdout
              else "the model held no subject out")
    print(f"resonance evaluate: warning: {seen} of the {len(trials)} trials are the model's "
          f"training trials; {advice}", file=sys.stderr)


def warn_rate(model, trials, command: str) -> None:
    """One warning line on stderr when some of ``trials`` are sampled off the rate the model
    was trained at (each trial's, :func:`intent.provenance.rate_mismatch`): its evidence
    accumulates per sample."""
    from intent.provenance import rate_mismatch, trial_rate_hz

    trials = list(trials)
    off = [(rate, trained) for rate in map(trial_rate_hz, trials)
           if (trained := rate_mismatch(model.provenance, rate)) is not None]
    if not off:
        return
    trained = off[0][1]
    rates = sorted(rate for rate, _ in off)
    which = ("the trials are" if len(off) == len(trials)
             else f"{len(off)} of the {len(trials)} trials are")
    at = f"{rates[0]:.0f}" if round(rates[0]) == round(rates[-1]) else \
        f"{rates[0]:.0f}-{rates[-1]:.0f}"
    risks = []
    if rates[-1] > trained:
        risks.append("placements may be taken for handovers")
    if rates[0] < trained:
        risks.append("handovers may be missed")
    print(f"resonance {command}: warning: {which} sampled at {at} Hz, the model was trained "
          f"at {trained:.0f} Hz: its evidence accumulates per sample, so "
          f"{' and '.join(risks)}; resample the trials or train at their rate",
          file=sys.stderr)


#: Trials whose leader begins further than this (m, median) from where the model's training
#: movements began are not in the model's frame (partners of the shipped dataset begin within
#: 0.1 m of it).
AWAY_FROM_MODEL_M = 0.5


def warn_away_from_model(model, trials, command: str) -> None:
    """One warning line on stderr when ``trials``' leader begins, at the median, further than
    :data:`AWAY_FROM_MODEL_M` from the model's onset reference (trials of another frame: a
    lab's origin elsewhere, the model read them in its own, and a reviewer's translated trials
    read 0.58 correct with no word)."""
    import numpy as np

    from sim.replay.evaluation import first_finite

    reference = model.leader_handover.onset_reference
    if reference is None:
        return
    starts = [start for start in map(first_finite, (trial.leader for trial in trials))
              if start is not None]
    if not starts:
        return
    away = float(np.median(np.linalg.norm(np.array(starts) - reference, axis=1)))
    if away > AWAY_FROM_MODEL_M:
        print(f"resonance {command}: warning: the trials' leader begins {away:.2f} m (median) "
              f"from where the model's training movements began: recorded in another frame? "
              f"(the model reads them in its own: decisions and the robot's reach are "
              f"wrong; train in the lab's frame, or map the trials into the model's)",
              file=sys.stderr)


def warn_unsafe_rule(model, command: str) -> None:
    """One warning line on stderr for a model whose training chose a stopping rule with no
    candidate safe (:func:`intent.training.stopping_rule_safe` of its provenance's training
    summary; ``train`` and ``cv`` warned of it, and a model file outlives their output)."""
    from intent.training import stopping_rule_safe
    from sim.commands.train import UNSAFE_RULE

    summary = model.provenance.get("training_summary")
    calibration = summary.get("calibration") if isinstance(summary, dict) else None
    if isinstance(calibration, dict) and not stopping_rule_safe(calibration):
        print(f"resonance {command}: warning: the model was calibrated, {UNSAFE_RULE}",
              file=sys.stderr)


def warn_frame(dataset, command: str) -> None:
    """One warning line on stderr when ``dataset``'s frame is not aligned, +y not from the
    leader toward the follower (:func:`sim.data.recordings.frame_warning`)."""
    from sim.data.recordings import frame_warning

    warning = frame_warning(dataset)
    if warning is not None:
        print(f"resonance {command}: warning: {warning}", file=sys.stderr)


def train_peers(model, names: tuple, seed: int = 0):
    """The peers ``names`` trained on the model's training trials (``{}`` with a note on
    stderr when those cannot be found), TEASER seeded with ``default_rng([seed, 1])`` as in
    ``resonance cv``."""
    import numpy as np

    from sim.data.stats import segment_wrist
    from sim.replay.peers import PeerOptions, fit_peers

    if not names:
        return {}
    trials, _, why = model_trials(model)
    if trials is None:
        print(f"resonance evaluate: peers left out: {why}", file=sys.stderr)
        return {}
    # Tuning the peers on inner folds takes minutes: say so before, not only after.
    print(f"resonance evaluate: training the peers ({', '.join(names)}) on the model's "
          f"{len(trials)} training trials (minutes; --peers with no name skips them)",
          file=sys.stderr, flush=True)
    segments = [segment_wrist(trial)[0] for trial in trials]
    peers, _ = fit_peers(trials, segments, model.kalman, model.gate.moving_speed,
                         PeerOptions(peers=names), np.random.default_rng([seed, 1]),
                         progress=lambda label: print(f"  trained peer: {label}",
                                                      file=sys.stderr, flush=True))
    return peers


def _fmt(value, spec=".2f", none="-"):
    return none if value is None else format(value, spec)


def _median(figure, spec=".2f") -> str:
    """A summary figure's ``{"median"}`` formatted, ``-`` when none applies (``None``: no
    handover engaged on has an arrival time to compare)."""
    return _fmt(None if figure is None else figure["median"], spec)


def print_summary(s: dict) -> None:
    """The evaluation summary as text (what ``resonance evaluate`` and the demo print)."""
    from sim.replay.evaluation import FRACTIONS

    q = s["decision_fraction_quartiles"]
    print(f"\naccuracy {s['accuracy']:.3f} ({s['undecided']} undecided); placements taken for "
          f"handovers {_fmt(s['false_handover_rate'], '.3f')} (coupling engaged on "
          f"{s['engaged_on_place']} placements); missed handovers "
          f"{_fmt(s['missed_handover_rate'], '.3f')}")
    if s.get("abandoned"):
        print(f"the coupling engaged on {s['abandoned']} trial(s) and let go before its end "
              "(counted as handovers: a robot there reached out and may not have taken the "
              "object)")
    if q:
        print(f"decision at fraction of the motion: quartiles {q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f}")
    if s["coupling_rmse_m"]:
        print(f"coupling RMSE median {s['coupling_rmse_m']['median']:.3f} m (gated), "
              f"{s['coupling_only_rmse_m']['median']:.3f} m (coupling engaged throughout); "
              f"arrival-time difference median {_median(s['arrival_time_difference_s'], '+.2f')}"
              " s")
    if s["final_distance_to_leader_m"]:
        print(f"final distance to the leader's hand median "
              f"{s['final_distance_to_leader_m']['median']:.3f} m (the recorded follower's: "
              f"{s['recorded_final_distance_to_leader_m']['median']:.3f} m)")
    if len(s["by_subject"]) > 1:
        print(f"\n{'subject':<22}{'trials':>7}{'correct':>9}{'false handover':>16}"
              f"{'missed handover':>17}")
        for subject, r in s["by_subject"].items():
            print(f"{subject:<22}{r['trials']:>7}{r['accuracy']:>9.2f}"
                  f"{_fmt(r['false_handover_rate'], '.2f'):>16}"
                  f"{_fmt(r['missed_handover_rate'], '.2f'):>17}")
    if "methods" in s:
        print_methods(s["methods"])
    else:
        print(f"\n{'observed':<22}" + "".join(f"{f:>6.0%}" for f in FRACTIONS))
        for name, row in s["accuracy_by_fraction"].items():
            print(f"{name:<22}" + "".join(f"{row[str(f)]:>6.2f}" for f in FRACTIONS))


def print_methods(methods: dict) -> None:
    """Every method side by side: its own decisions (accuracy, placements taken for
    handovers, missed handovers, median decision fraction, HM), then forced accuracy and
    false handovers by observed fraction of the motion."""
    from sim.replay.evaluation import FRACTIONS

    print(f"\n{'method':<20}{'correct':>9}{'false hand.':>12}{'missed':>8}"
          f"{'median decision':>17}{'HM':>7}")
    for name, m in methods.items():
        print(f"{name:<20}{_fmt(m['accuracy']):>9}{_fmt(m['false_handover_rate'], '.3f'):>12}"
              f"{_fmt(m['missed_handover_rate']):>8}{_fmt(m['decision_fraction_median']):>17}"
              f"{_fmt(m['hm']):>7}")
    for name, m in methods.items():
        if m["decided_before_onset"]:
            # Earliness is clipped at the onset: such decisions all count as the earliest.
            print(f"note: {name} decided {m['decided_before_onset']} of {m['trials']} trials "
                  f"before the motion's onset ({m['decided_before_onset_correct']} right), "
                  "from the hand at rest or a recording cut to the motion: its HM counts "
                  "each as a decision at 0 % of the motion")
    for title, key in (("forced accuracy", "accuracy_by_fraction"),
                       ("forced false handovers", "false_handover_rate_by_fraction")):
        print(f"\n{title + ', observed':<24}" + "".join(f"{f:>6.0%}" for f in FRACTIONS))
        for name, m in methods.items():
            print(f"{name:<24}" + "".join(f"{_fmt(m[key][str(f)]):>6}" for f in FRACTIONS))


def run(args) -> int:
    from dynamics.errors import DataError
    from intent.bundle import load_handover_model
    from sim.commands.progress import Progress
    from sim.data.recordings import read_dataset, select_subjects
    from sim.data.stats import segment_wrist
    from sim.replay.compare import method_records, summarise_methods
    from sim.replay.evaluation import evaluate_trials, summarise_evaluation

    model = load_handover_model(args.model)
    dataset = read_dataset(args.dataset)
    if args.subjects:
        dataset = select_subjects(dataset, args.subjects)
    if not len(dataset):
        raise DataError("no trials to evaluate", path=args.dataset)
    warn_training_trials(model, args.dataset, dataset.trials)
    warn_rate(model, dataset.trials, "evaluate")
    warn_away_from_model(model, dataset.trials, "evaluate")
    warn_unsafe_rule(model, "evaluate")
    warn_frame(dataset, "evaluate")
    # Every trial's motion is found first: a trial too short to score stops the command
    # before any work, naming its file.
    segments = [segment_wrist(trial)[0] for trial in dataset.trials]
    peers = train_peers(model, wanted_peers(args.peers, "evaluate"))
    progress = Progress(len(dataset), "trial")
    results = evaluate_trials(model, dataset.trials, segments,
                              lambda trial: progress.step(trial.trial_id))
    summary = summarise_evaluation(results)
    records = method_records(dataset.trials, segments, results, model, peers)
    summary["methods"] = summarise_methods(records)
    width = max(16, *(len(trial.trial_id) + 2 for trial in dataset.trials))
    print(f"{'trial':<{width}}{'label':<10}{'decision':<11}{'t (s)':>9}{'fraction':>9}"
          f"{'RMSE m':>8}{'coupling-only':>14}{'arrival s':>10}{'final m':>9}")
    for r in (result.json for result in results):
        print(f"{r['trial_id']:<{width}}{r['label']:<10}{r['decision']:<11}"
              f"{_fmt(r['decision_time'], '.3f'):>9}{_fmt(r['decision_fraction']):>9}"
              f"{_fmt(r['coupling_rmse_m'], '.3f'):>8}{_fmt(r['coupling_only_rmse_m'], '.3f'):>14}"
              f"{_fmt(r['arrival_time_difference_s']):>10}"
              f"{_fmt(r['final_distance_to_leader_m'], '.3f'):>9}")
    print_summary(summary)
    if args.json is not None:
        write_json_report(args.json, {"trials": [{**r.json, "methods": record["methods"]}
                                                 for r, record in zip(results, records,
                                                                      strict=True)],
                                      "summary": summary})
    return 0
