"""The robustness envelope of ``make robustness`` (issue 14): how much marker noise, how long a
gap in the stream, and which sampling rates a handover survives.

The default training on the shipped dataset's training split (dyads 07 and 08 held out; or
``--model``), then every held-out handover that the unperturbed stream completes (engaged at
the end, the ideal hand within 3 cm of the meeting point: ``_robust.completes``) streamed
again with Gaussian marker noise of sd ``sigma``, and with one gap (every sample missing)
of ``g`` seconds starting at 10, 40 or 70 % of the reach, and resampled at other rates
with 20 % timing jitter; ``--sim`` also replays the envelope's corner through the simulated
iCub (PyBullet).
Prints the completion rates (seeded, reproducible):

    PYTHONPATH=. python tests/robustness_envelope.py [--model M] [--seeds N] [--sim]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _perturb import HELD_OUT, perturb, trial_stream  # noqa: E402
from _robust import completes, engaged_fraction, gap_in_reach  # noqa: E402

NOISE_MM = (0.0, 0.5, 1.0, 2.0, 3.0, 5.0)
GAPS_S = (0.0, 0.1, 0.2, 0.3, 0.5)
#: A handover "with a margin" engages, unperturbed, before this part of its reach.
MARGIN_FRACTION = 0.6
RATES_HZ = (30.0, 60.0, 90.0, 120.0, 240.0, 360.0)
GAP_STARTS = (0.1, 0.4, 0.7)


def _model(path):
    from intent.bundle import load_handover_model
    from intent.training import train_handover_model
    from sim.commands.demo import SHIPPED_DATASET
    from sim.commands.workers import available_cores, worker_pool
    from sim.data.recordings import read_dataset, split_by_subject

    dataset = read_dataset(SHIPPED_DATASET)
    _, test = split_by_subject(dataset, list(HELD_OUT))
    if path is not None:
        return load_handover_model(path), test
    train, _ = split_by_subject(dataset, list(HELD_OUT))
    with worker_pool(available_cores()) as pool:
        model, _ = train_handover_model(train.trials, np.random.default_rng(0), executor=pool)
    return model, test


def main(argv=None) -> int:
    from sim.runtime import numeric_runtime

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path)
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--sim", action="store_true")
    args = parser.parse_args(argv)
    start = time.monotonic()
    with numeric_runtime():
        model, test = _model(args.model)
        handovers = [tr for tr in test.with_label("handover")]
        base = [tr for tr in handovers if completes(model, tr, *trial_stream(tr))]
        fractions = {tr.trial_id: engaged_fraction(model, tr) for tr in base}
        margin = [tr for tr in base if fractions[tr.trial_id] < MARGIN_FRACTION]
        print(f"held-out handovers: {len(handovers)}, completed unperturbed: {len(base)}, "
              f"engaged before {MARGIN_FRACTION:.0%} of the reach: {len(margin)} (engaged at "
              + ", ".join(f"{f:.2f}" for f in sorted(fractions.values())) + ")")
        print(f"completion rate, every completed handover / those engaged before "
              f"{MARGIN_FRACTION:.0%} of the reach (noise sd mm x gap s; the gap at 10, 40 "
              f"or 70 % of the reach, {args.seeds} noise seeds)")
        print("noise \\ gap  " + "".join(f"{g:>12.1f}" for g in GAPS_S))
        keep = {tr.trial_id for tr in margin}
        for sigma in NOISE_MM:
            row = []
            for gap in GAPS_S:
                runs = [(tr.trial_id in keep, completes(model, tr, *perturb(trial_stream(tr), (
                    [("noise", sigma / 1000, seed)] if sigma else [])
                    + ([gap_in_reach(tr, gap, where)] if gap else []))))
                    for tr in base for seed in range(args.seeds if sigma else 1)
                    for where in (GAP_STARTS if gap else (0.0,))]
                every = np.mean([done for _, done in runs])
                kept = np.mean([done for inside, done in runs if inside])
                row.append(f"{every:.2f}/{kept:.2f}")
            print(f"{sigma:>8.1f} mm  " + "".join(f"{r:>12}" for r in row))
        print("completion rate by sampling rate (20 % timing jitter, 0.5 mm noise), every "
              "completed handover")
        for rate in RATES_HZ:
            runs = [completes(model, tr, *perturb(trial_stream(tr), [
                ("rate", rate, 0.2, seed), ("noise", 0.0005, seed)]))
                for tr in base for seed in range(args.seeds)]
            print(f"{rate:>8.0f} Hz {np.mean(runs):>7.2f}")
        if args.sim:
            _sim(model, base)
    print(f"({time.monotonic() - start:.0f} s)")
    return 0


def _sim(model, base) -> None:
    """The envelope's corner replayed through the simulated iCub."""
    from sim.data.recordings import Trial
    from sim.replay.session import replay_trials
    from sim.robot.config import RobotConfig
    from sim.robot.embodiment import prepare_robot

    print("simulated iCub (PyBullet), the envelope's corner: 1 mm noise and a 0.3 s gap at "
          "40 % of the reach:")
    with prepare_robot(model, RobotConfig(), np.random.default_rng(0)) as kit:
        outcomes = []
        for tr in base:
            t, x = perturb(trial_stream(tr), [("noise", 0.001, 0), gap_in_reach(tr, 0.3, 0.4)])
            trial = Trial(tr.trial_id, tr.label, tr.subject, t, x, tr.follower)
            clean = replay_trials(model, [tr], kit=kit)["outcome"]
            outcomes.append((tr.trial_id, clean,
                             replay_trials(model, [trial], kit=kit)["outcome"]))
    done = [(name, perturbed) for name, clean, perturbed in outcomes if clean == "success"]
    print(f"  successes unperturbed {len(done)}/{len(outcomes)}, perturbed "
          f"{sum(o == 'success' for _, o in done)}/{len(done)} of those"
          + "".join(f"; {name}: {o}" for name, o in done if o != "success"))


if __name__ == "__main__":
    sys.exit(main())
