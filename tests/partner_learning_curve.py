"""How ours' held-out figures grow with the number of training partners (issue 12): for a lab
deciding how many partners to record, and to test whether the shipped dataset's remaining
errors are a matter of too few partners.

For each of the dataset's folds (``folds.csv``) and each number ``k`` of training partners,
ours is trained (the default training, seed 0, as ``resonance cv`` trains a fold) on ``k`` of
the fold's training subjects and evaluated on the fold's held-out subjects, each subject's
trials as one session, exactly as ``resonance cv`` evaluates them; the held-out trials of
every fold are pooled per ``k``. ``k`` below the number of training subjects is pooled over
``--subsets`` subsets per fold, drawn without replacement from a seeded generator (seed 0);
the largest ``k`` is the fold's whole training set, i.e. ours in ``resonance cv``. Nothing
is chosen on the held-out trials: this is a measurement, no setting comes from it. Prints a
Markdown table:

    PYTHONPATH=. python tests/partner_learning_curve.py [DATASET] [--partners 3 4 5 6]
        [--subsets 2] [--safety count|partner] [--workers N]
"""

from __future__ import annotations

import itertools
import time

import numpy as np


def _specs(dataset, folds, partners, subsets: int, options=None) -> list[tuple[int, object]]:
    """``(k, FoldSpec)`` pairs: per fold and ``k``, up to ``subsets`` distinct ``k``-subsets
    of the fold's training subjects (all of them when there are no more), no peers, trained
    with ``options`` (``TrainingOptions``; None: the defaults)."""
    from intent.training import TrainingOptions
    from sim.replay.cv import FoldSpec

    options = options or TrainingOptions()
    rng = np.random.default_rng(0)
    specs = []
    for index, held_out in enumerate(folds):
        held = set(held_out)
        training = sorted({tr.subject for tr in dataset.trials if tr.subject not in held})
        test = tuple(tr for tr in dataset.trials if tr.subject in held)
        for k in partners:
            if k > len(training):
                continue
            combos = list(itertools.combinations(training, k))
            chosen = (combos if len(combos) <= subsets
                      else [combos[i] for i in sorted(rng.choice(len(combos), subsets,
                                                                  replace=False))])
            for subjects in chosen:
                train = tuple(tr for tr in dataset.trials if tr.subject in set(subjects))
                specs.append((k, FoldSpec(index, tuple(held_out), train, test,
                                          training=options, peers=None, threads=1)))
    return specs


def _run(spec) -> dict:
    from sim.replay.cv import run_fold

    fold = run_fold(spec)
    fold.pop("model")
    return fold


def _row(k: int, runs: list[dict]) -> str:
    """One table row: ``runs`` are fold results; each subset's held-out trials count once."""
    from sim.replay.cv import pool_folds

    ours = pool_folds(runs)["methods"]["ours"]
    forced = ours["accuracy_by_fraction"]
    return (f"| {k} | {len(runs)} | {ours['trials']} | {ours['accuracy']:.3f} | "
            f"{ours['false_handover_rate']:.3f} | {ours['missed_handover_rate']:.3f} | "
            f"{ours['decision_fraction_median']:.2f} | {ours['hm']:.3f} | "
            f"{forced['0.4']:.2f} / {forced['0.5']:.2f} / {forced['0.6']:.2f} |")


def _training_row(k: int, subjects, fold: dict) -> str:
    """One training's row: its partners, the stopping rule it chose and its held-out figures."""
    from sim.replay.cv import pool_folds

    ours = pool_folds([fold])["methods"]["ours"]
    cal = fold["calibration"]
    return (f"| {k} | {fold['index'] + 1} | {' '.join(s[-2:] for s in subjects)} | "
            f"{cal['evidence_scale'] * cal['tau']:.2f} | {cal['lower']:g} | "
            f"{cal['handover_min_phase']:g} | {ours['accuracy']:.3f} | "
            f"{ours['false_handover_rate']:.3f} | {ours['missed_handover_rate']:.3f} | "
            f"{ours['decision_fraction_median']:.2f} |")


def main(argv=None) -> int:
    from stopping_rule_candidates import outer_folds, script_parser, spawn_pool

    from intent.training import TrainingOptions

    parser = script_parser(__doc__)
    parser.add_argument("--partners", type=int, nargs="+", default=[3, 4, 5, 6])
    parser.add_argument("--subsets", type=int, default=2)
    parser.add_argument("--safety", choices=("count", "partner"), default=None,
                        help="TrainingOptions.stopping_safety of every training (default: "
                             "training's)")
    args = parser.parse_args(argv)
    start = time.monotonic()
    dataset, folds, how, _ = outer_folds(args.dataset)
    specs = _specs(dataset, folds, sorted(set(args.partners)), args.subsets,
                   TrainingOptions(stopping_safety=args.safety) if args.safety else None)
    print(f"{len(specs)} trainings over {len(folds)} folds ({how})", flush=True)
    by_k: dict[int, list] = {}
    rows = []
    with spawn_pool(args.workers) as pool:
        for done, ((k, spec), fold) in enumerate(zip(specs, pool.map(_run, [s for _, s in specs]),
                                                  strict=True), start=1):
            by_k.setdefault(k, []).append(fold)
            rows.append(_training_row(k, sorted({tr.subject for tr in spec.train}), fold))
            print(f"  {done}/{len(specs)}: {k} partners, fold {fold['index'] + 1} "
                  f"({time.monotonic() - start:.0f} s)", flush=True)
    print("| training partners | trainings | held-out trials | correct | placements taken for "
          "handovers | missed handovers | median decision | HM | forced 40 / 50 / 60 % |")
    print("|---|---|---|---|---|---|---|---|---|")
    for k in sorted(by_k):
        print(_row(k, by_k[k]))
    print("\n| training partners | fold | partners (dyad numbers) | evidence scale x tau | "
          "place threshold | wait | correct | placements taken for handovers | "
          "missed handovers | median decision |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    print(f"({time.monotonic() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
