"""``resonance replay MODEL (TRIAL.csv... | DATASET)``: recorded trials through the pipeline and,
with ``--sim``, the simulated iCub.

Trial files are played back to back as one session (the paper's HRI experiment: place,
pick up, hand over); a dataset folder replays every trial on its own (its own stream and
scene), on the local cores, each subject's in one worker in the order recorded so that a model
that adapts to its partner carries what it learnt from one trial to the next, with the
HandoverSim-style table.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from sim.commands.arguments import check_gui, count, seed
from sim.commands.outputs import FILE, report_trace, write_json_report


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "replay", help="recorded trials through the pipeline and the simulated iCub")
    parser.add_argument("model", type=Path, metavar="MODEL", help="a trained model file")
    parser.add_argument("inputs", type=Path, nargs="+", metavar="TRIAL.csv | DATASET",
                        help="trial files (one session, back to back), or one dataset folder")
    parser.add_argument("--sim", action="store_true",
                        help="through the simulated iCub in PyBullet (otherwise the pipeline "
                             "alone, with an ideal velocity-controlled hand)")
    parser.add_argument("--gui", action="store_true",
                        help="PyBullet's GUI (with --sim; needs a display)")
    parser.add_argument("--realtime", action="store_true",
                        help="at the recording's pace (default: as fast as possible)")
    parser.add_argument("--subjects", nargs="+", metavar="SUBJECT",
                        help="only these subjects' trials (a dataset)")
    parser.add_argument("--label", choices=("handover", "place"),
                        help="the action of trial files that are not in a dataset's manifest")
    parser.add_argument("--frame", type=Path, metavar="CALIB.json",
                        help="where the robot stands, with --sim (default: facing the "
                             "leader, its handover point on the learned one)")
    parser.add_argument("--workers", type=count, default=None, metavar="N",
                        help="processes for a dataset (default: the cores, at most 2)")
    parser.add_argument("--seed", type=seed, default=0,
                        help="seed of the workspace map (default 0)")
    parser.add_argument("--trace", type=Path, metavar="FILE.rrd",
                        help="write a Rerun trace of the session (trial files)")
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the results here")
    parser.set_defaults(run=run, outputs={"json": FILE, "trace": FILE})


def _fmt(value, spec=".2f"):
    return "-" if value is None else format(value, spec)


def _print_segments(segments) -> None:
    width = max(16, *(len(s["trial_id"]) + 2 for s in segments))
    print(f"{'trial':<{width}}{'label':<10}{'decision':<11}{'t (s)':>8}{'outcome':>9}"
          f"{'hands m':>9}{'to transfer s':>15}{'path m':>8}{'arrival s':>10}{'peak s':>8}"
          f"{'path RMSE m':>12}")
    for s in segments:
        print(f"{s['trial_id']:<{width}}{s['label']:<10}{s['decision']:<11}"
              f"{_fmt(s['decision_time']):>8}{s['outcome'] or '-':>9}"
              f"{_fmt(s['closest_hands_m'], '.3f'):>9}{_fmt(s['onset_to_transfer_s']):>15}"
              f"{_fmt(s['path_length_m']):>8}{_fmt(s['arrival_time_difference_s'], '+.2f'):>10}"
              f"{_fmt(s['peak_speed_time_difference_s'], '+.2f'):>8}"
              f"{_fmt(s['mapped_path_rmse_m'], '.3f'):>12}")


def print_outcome_table(summary: dict) -> None:
    """HandoverSim's table, overall and per subject (what ``replay DATASET`` and the demo
    print)."""
    rows = [("all", summary), *summary["by_subject"].items()] if len(
        summary["by_subject"]) > 1 else [("all", summary)]
    print(f"\n{'subject':<12}{'handovers':>10}{'success':>9}{'contact':>9}{'drop':>7}"
          f"{'timeout':>9}{'to transfer s':>15}{'placements':>12}{'stayed':>8}"
          f"{'touched':>9}")
    for name, r in rows:
        print(f"{name:<12}{r['handover']:>10}{_fmt(r['success_rate']):>9}"
              f"{_fmt(r['contact_rate']):>9}{_fmt(r['drop_rate']):>7}"
              f"{_fmt(r['timeout_rate']):>9}{_fmt(r['mean_onset_to_transfer_s']):>15}"
              f"{r['place']:>12}{_fmt(r['placements_stayed_rate']):>8}"
              f"{r['touched_person']:>9}")
    h = summary.get("human_likeness")
    if h and h["arrival_time_difference_s"] is not None:
        print(f"successful reaches against the recorded follower (medians): arrival "
              f"{h['arrival_time_difference_s']:+.2f} s, peak speed "
              f"{h['peak_speed_time_difference_s']:+.2f} s, path RMSE "
              f"{100 * h['mapped_path_rmse_m']:.1f} cm after mapping (the robot's path is the "
              f"human's scaled by {h['path_scale']:.2f})")


def _trials_from_files(paths, label):
    """Trial files as Trial records: label and subject from their dataset's manifest when
    they sit in one's ``trials/`` folder, else ``label`` (required) and subject ``replay``.
    Returns the trials and the datasets they were found in (each read once)."""
    from dynamics.errors import DataError
    from sim.data.recordings import read_dataset, read_trial, trial_id_from

    trials, datasets = [], {}
    for path in paths:
        if not path.is_file():
            raise DataError("no such trial file or dataset folder", path)
        root = path.resolve().parent.parent
        known = None
        if (root / "manifest.csv").is_file():
            if root not in datasets:
                datasets[root] = read_dataset(root)
            known = next((t for t in datasets[root].trials
                          if Path(t.source).resolve() == path.resolve()), None)
        if known is not None:
            if label is not None and label != known.label:
                raise DataError(f"its dataset's manifest labels it {known.label}; --label "
                                f"{label} disagrees (the manifest's label is used: drop "
                                "--label)", path, field="label")
            trials.append(known)
            continue
        if label is None:
            raise DataError("not in a dataset's manifest: say its action with --label "
                            "handover|place", path)
        # Any file name replays: its id keeps the characters a trial id may hold.
        trials.append(read_trial(path, trial_id_from(path.stem, "trial"), label, "replay"))
    return _distinct_ids(trials), list(datasets.values())


def _distinct_ids(trials):
    """The session's trials with ids made distinct in the order given: a second trial whose
    id is taken (the same file replayed twice, or ``a b.csv`` beside ``a_b.csv``) gets the
    first free ``ID_2``, ``ID_3``, ... so that every record of the output names one trial."""
    taken = {trial.trial_id for trial in trials}
    seen = set()
    distinct = []
    for trial in trials:
        trial_id = trial.trial_id
        if trial_id in seen:
            n = 2
            while f"{trial.trial_id}_{n}" in taken:
                n += 1
            trial_id = f"{trial.trial_id}_{n}"
            taken.add(trial_id)
            trial = dataclasses.replace(trial, trial_id=trial_id)
        seen.add(trial_id)
        distinct.append(trial)
    return distinct


def run(args) -> int:
    from dynamics.errors import DataError
    from intent.bundle import load_handover_model
    from sim.commands.evaluate import (
        warn_away_from_model,
        warn_frame,
        warn_rate,
        warn_unsafe_rule,
    )
    from sim.data.recordings import read_dataset, select_subjects
    from sim.replay.session import replay_trials, summarise_replays
    from sim.robot.frames import check_default_frame, read_calibration

    dataset_mode = len(args.inputs) == 1 and args.inputs[0].is_dir()
    if dataset_mode:
        # A dataset is replayed in worker processes, trial by trial as fast as they go:
        # what shows or paces one session does not apply (whether or not there is a display
        # to show it on: said first).
        for flag, given in (("--trace writes", args.trace is not None),
                            ("--gui shows", args.gui), ("--realtime paces", args.realtime),
                            ("--label names the action of", args.label is not None)):
            if given:
                raise DataError(f"{flag} one session: give trial files, not a dataset",
                                args.inputs[0])
    # Without --sim there is no robot: nothing for a window to show, nowhere to stand it.
    for flag, given in (("--gui shows", args.gui), ("--frame places", args.frame is not None)):
        if given and not args.sim:
            raise DataError(f"{flag} the simulated iCub: add --sim")
    check_gui(args.gui)
    model = load_handover_model(args.model)
    warn_unsafe_rule(model, "replay")
    calibration = read_calibration(args.frame) if args.frame is not None else None
    if args.sim and calibration is None:
        # Before any work (a dataset's sessions are replayed in worker processes).
        check_default_frame(model.handover_point, model.cds.slave.attractor)
    if dataset_mode:
        dataset = read_dataset(args.inputs[0])
        warn_frame(dataset, "replay")
        if args.subjects:
            dataset = select_subjects(dataset, args.subjects)
        warn_rate(model, dataset.trials, "replay")
        warn_away_from_model(model, dataset.trials, "replay")
        records = _replay_dataset(args, dataset.trials, calibration)
        _print_segments(records)
        summary = summarise_replays(records) if args.sim else None
        if summary is not None:
            print_outcome_table(summary)
        result = {"trials": records, "summary": summary}
    else:
        # Trial files are one session, replayed here: a dataset's options do not apply.
        for path in args.inputs:
            if path.is_dir():
                raise DataError("give one dataset folder alone, or trial files", path)
        for flag, given in (("--subjects", bool(args.subjects)),
                            ("--workers", args.workers is not None)):
            if given:
                raise DataError(f"{flag} applies to a dataset folder, not to trial files",
                                args.inputs[0])
        trials, datasets = _trials_from_files(args.inputs, args.label)
        for dataset in datasets:
            warn_frame(dataset, "replay")
        warn_rate(model, trials, "replay")
        warn_away_from_model(model, trials, "replay")
        tracer = None
        if args.trace is not None:
            from sim.trace.tracer import Tracer

            tracer = Tracer(args.trace)
        try:
            result = replay_trials(model, trials, calibration=calibration,
                                   realtime=args.realtime, gui=args.gui, tracer=tracer,
                                   seed=args.seed, sim=args.sim)
        finally:
            if tracer is not None:
                tracer.close()
        _print_segments(result["segments"])
        if tracer is not None:
            report_trace(args.trace)
    if args.json is not None:
        write_json_report(args.json, result)
    return 0


# Parallel replay of a dataset: one robot kit per worker process. ---------------------------
_WORKER: dict = {}


def _start_worker(model_path, calibration, seed, sim, done) -> None:
    import numpy as np

    from intent.bundle import load_handover_model
    from sim.robot.config import RobotConfig
    from sim.robot.embodiment import prepare_robot

    model = load_handover_model(model_path)
    kit = prepare_robot(model, RobotConfig(), np.random.default_rng(seed),
                        calibration) if sim else None
    _WORKER.update(model=model, kit=kit, sim=sim, done=done)


def _replay_partner(trials) -> list[dict]:
    from sim.replay.session import replay_partner_session

    def announce(segment):
        _WORKER["done"].put(f"{segment['trial_id']} ({segment['subject']})")

    return replay_partner_session(_WORKER["model"], trials, kit=_WORKER["kit"],
                                  sim=_WORKER["sim"], on_trial=announce)


def _replay_dataset(args, trials, calibration) -> list[dict]:
    import multiprocessing
    import queue

    from sim.commands.progress import Progress
    from sim.commands.workers import process_pool

    workers = args.workers or min(2, os.cpu_count() or 1)
    subjects = sorted({trial.subject for trial in trials})
    progress = Progress(len(trials), "trial")
    context = multiprocessing.get_context("spawn")
    done = context.Queue()
    records = {}
    with process_pool(workers, initializer=_start_worker,
                      initargs=(args.model, calibration, args.seed, args.sim, done)) as pool:
        # One partner's trials in one worker, in the order recorded: each replayed alone, the
        # recognizer carrying what it learnt of the partner from one to the next. Each
        # trial is announced as it is done.
        pending = {pool.submit(_replay_partner, [tr for tr in trials if tr.subject == subject])
                   for subject in subjects}
        while pending:
            try:
                progress.step(done.get(timeout=0.2))
                continue
            except queue.Empty:
                pass
            finished = {future for future in pending if future.done()}
            for future in finished:
                records.update((record["trial_id"], record) for record in future.result())
            pending -= finished
        # Announcements still in transit when the last partner's replay returned.
        while progress.count < len(trials):
            try:
                progress.step(done.get(timeout=5.0))
            except queue.Empty:
                break
    return [records[trial.trial_id] for trial in trials]
