"""``resonance evaluate MODEL DATASET [--json FILE]``: stream every trial through the pipeline."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from sim.commands.outputs import FILE


def register(subparsers) -> None:
    parser = subparsers.add_parser("evaluate", help="stream every trial through the pipeline")
    parser.add_argument("model", type=Path, metavar="MODEL", help="a trained model file")
    parser.add_argument("dataset", type=Path, metavar="DATASET", help="a dataset folder")
    parser.add_argument("--subjects", nargs="+", metavar="SUBJECT",
                        help="only these subjects' trials (e.g. those held out of training)")
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the results here")
    parser.set_defaults(run=run, outputs={"json": FILE})


def _fmt(value, spec=".2f", none="-"):
    return none if value is None else format(value, spec)


def print_summary(s: dict) -> None:
    """The evaluation summary as text (what ``resonance evaluate`` and the demo print)."""
    from sim.replay.evaluation import FRACTIONS

    q = s["decision_fraction_quartiles"]
    print(f"\naccuracy {s['accuracy']:.3f} ({s['undecided']} undecided); placements taken for "
          f"handovers {_fmt(s['false_handover_rate'], '.3f')} (coupling engaged on "
          f"{s['engaged_on_place']} placements); missed handovers "
          f"{_fmt(s['missed_handover_rate'], '.3f')}")
    if q:
        print(f"decision at fraction of the motion: quartiles {q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f}")
    if s["coupling_rmse_m"]:
        print(f"coupling RMSE median {s['coupling_rmse_m']['median']:.3f} m (gated), "
              f"{s['coupling_only_rmse_m']['median']:.3f} m (coupling engaged throughout); "
              f"arrival-time difference median {s['arrival_time_difference_s']['median']:+.2f} s")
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
    print(f"\n{'observed':<22}" + "".join(f"{f:>6.0%}" for f in FRACTIONS))
    for name, row in s["accuracy_by_fraction"].items():
        print(f"{name:<22}" + "".join(f"{row[str(f)]:>6.2f}" for f in FRACTIONS))


def run(args) -> int:
    from dynamics.errors import DataError
    from intent.bundle import load_handover_model
    from sim.commands.progress import Progress
    from sim.data.recordings import read_dataset, select_subjects
    from sim.data.stats import segment_wrist
    from sim.replay.evaluation import evaluate_trial, summarise_evaluation

    model = load_handover_model(args.model)
    dataset = read_dataset(args.dataset)
    if args.subjects:
        dataset = select_subjects(dataset, args.subjects)
    if not len(dataset):
        raise DataError("no trials to evaluate", path=args.dataset)
    # Every trial's motion is found first: a trial too short to score stops the command
    # before any work, naming its file.
    segments = [segment_wrist(trial)[0] for trial in dataset.trials]
    progress = Progress(len(dataset), "trial")
    results = []
    for trial, segment in zip(dataset.trials, segments, strict=True):
        results.append(evaluate_trial(model, trial, segment))
        progress.step(trial.trial_id)
    summary = summarise_evaluation(results)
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
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"trials": [r.json for r in results],
                                         "summary": summary}, indent=2) + "\n")
        print(f"wrote {args.json}", file=sys.stderr)
    return 0
