"""``resonance live MODEL (--stream NAME | --human ...)``: a live session on an LSL wrist stream
(see :mod:`sim.live.runner`).

JSON (``--json``)::

    {"samples": {"received", "lost", "backward", "dropped", "not_recorded", "rate_hz",
                 "measured_rate_hz", "unit", "channels"},
     "latency_ms": {"p50", "p99", "max"}, "tick_period_ms": {"p50", "p99", "max"},
     "tick_start_lateness_ms": {...}, "tick_command_ms": {...}, "tick_work_ms": {...},
     "ticks", "deadline_misses", "skipped_deadlines", "overruns",
     "world_lag_ms": {...},
     "missed_ticks": [{"t", "late_ms", "command_ms", "work_ms", "missed",
                       "skipped_after"}], "scheduling",
     "session_cpu",
     "budget_ms": {"per_sample", "per_tick"},
     "faults": [{"t", "kind", "detail"}], "transfers": [t, ...],
     "movements": [{"start", "end", "decision", "handover_t", "max_hand_from_rest_m",
                    "taken"}],
     "outcome", "transfer_time", "contact_time", "drop_time", "back_offs", "closest_hands_m",
     "max_hand_from_rest_m", "session_start_lsl_s", "first_sample_s", "duration_s",
     "ended", "failure", "parked", "gate_phases"}

(times on the session's clock, s, whose zero is ``session_start_lsl_s`` on LSL's clock, to line
the session up with other logs of the same machine; ``first_sample_s``: when the first sample
reached the pipeline, from which ``duration_s``, the session's length, and ``--duration``
count. ``ended``: ``duration``, ``publisher ended`` (``--human``), ``interrupted`` (Ctrl-C,
SIGTERM) or ``failed`` (a sample the session could not take: ``failure`` says why, e.g. the
recording's disk full, null otherwise; the command then ends with it, exit code 2);
``parked``: whether the robot's hand was back at rest (or a taken object carried back)
within 3 s after the session, null without ``--sim`` or when no sample with a usable wrist
(measured, within 3 m of the handover point) reached the pipeline. ``rate_hz``: the
declared rate, ``measured_rate_hz`` the median of the last connection's first intervals (at
least 20 over at least 1 s, or all of a shorter connection's; null before any); ``lost``:
samples missing from the gaps between timestamps, at the declared rate or, when it is more
than 25 % above the measured one, the measured one, less those dropped as stale.
``transfers``: the control ticks at which the robot was seen holding the object alone, one a
handover (the physics' own time of the first, ``transfer_time``, is up to a tick, 10 ms,
before).
``dropped``:
samples whose timestamp was not finite or more than 200 ms from this machine's clock, received
but not used; ``not_recorded``: samples the pipeline saw that ``--record`` left out, their time
not after the one before (duplicates, a clock gone back). A deadline miss is a tick whose
command reached the arm after the next tick's deadline, or a deadline that passed with no tick
at all while one before it ran long (``skipped_deadlines``; each listed tick's
``skipped_after``); an overrun is a tick whose whole work ended after it; ``missed_ticks``
lists both kinds. ``world_lag_ms``: how far the simulated world's physics, which stops 2 ms
before the next deadline and catches up at the next tick, lagged the session's clock;
``session_cpu``: the core the session ran on (``--cpu``), or null. A movement is one gate
cycle, from the hand starting to move to its coming back to rest where it began, or to the
pipeline's reset (``stream lost``, a sender back: the fault's time); a movement
decided ``place`` whose ``max_hand_from_rest_m`` is under 5 cm is a placement the robot stayed
through, one decided ``handover`` is ``taken`` if the object passed to the robot during it
(``handover_t``: when it was decided so, last; ``end``: null for a movement still under way
when the session ended). ``outcome``: the first contact or drop, else ``success`` if every
handover was taken, else ``timeout`` if one was not within its movement or within 3 s of its
decision, else ``unfinished`` (the session ended less than 3 s after a handover's decision,
the object not taken yet); ``stayed`` or ``reached`` for placements only; null without
``--sim`` or when no sample reached the pipeline. ``gate_phases``: the gate's phases in the
order the trace's ``plots/gate`` indexes them.)
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

from dynamics.errors import MotorResonanceError
from sim.commands.arguments import check_gui, seconds, stream_name
from sim.commands.outputs import FILE, report_trace, write_json_report

#: How long (s) a session started with --human runs on after the publisher has finished.
AFTER_HUMAN_S = 1.5
#: How long the --human publisher waits for this session to subscribe (it starts first).
HUMAN_WAIT_S = 30.0
#: After a transfer, the person's hand resting this long (s) gets the object back.
LIVE_GIVE_BACK_S = 1.0
#: How long (s) a session waits for its stream to appear by default, and for the stream of
#: its own --human publisher.
STREAM_TIMEOUT_S = 5.0
HUMAN_START_TIMEOUT_S = 60.0


class InterruptedBeforeStart(KeyboardInterrupt):
    """Ctrl-C or SIGTERM while a session was being set up or waiting for its stream: nothing
    of it is kept (its trace and recording are removed, as for a stream never found)."""


class SessionFailed(MotorResonanceError):
    """The session stopped on a sample it could not take (the JSON's ``failure``): its arm
    parked, its report, trace and recording (up to that sample) written."""


def register(subparsers) -> None:
    parser = subparsers.add_parser("live", help="a live session on an LSL wrist stream")
    parser.add_argument("model", type=Path, metavar="MODEL", help="a trained model file")
    parser.add_argument("--stream", type=stream_name, default=None, metavar="NAME",
                        help="the LSL stream's name (with --human: the child's stream)")
    parser.add_argument("--channels", nargs=3, metavar="LABEL",
                        help="the wrist's x, y, z channels by label (default: the first three "
                             "position channels, or a three-channel stream's three)")
    parser.add_argument("--frame", type=Path, metavar="CALIB.json",
                        help="capture2task (the capture frame to the model's) and, optionally, "
                             "root2task (where the robot stands)")
    parser.add_argument("--sim", action="store_true", help="drive the simulated iCub")
    parser.add_argument("--gui", action="store_true", help="PyBullet's GUI (needs a display)")
    parser.add_argument("--duration", type=seconds, default=None, metavar="S",
                        help="stop this many seconds after the first sample (default: "
                             "until the --human publisher ends, or Ctrl-C)")
    parser.add_argument("--timeout", type=seconds, default=None, metavar="S",
                        help=f"how long to wait for the stream to appear, and then for "
                             f"its first sample (each; default "
                             f"{STREAM_TIMEOUT_S:g} s; with --human {HUMAN_START_TIMEOUT_S:g} "
                             "s, ended at once if the publisher exits)")
    parser.add_argument("--trace", type=Path, metavar="FILE.rrd", help="a Rerun trace")
    parser.add_argument("--record", type=Path, metavar="F.csv",
                        help="every sample the pipeline saw, in the trial layout")
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the figures here")
    parser.add_argument("--cpu", type=int, default=None, metavar="N",
                        help="run the session (its control loop, the receiver's and liblsl's "
                             "threads) on this core only (default: wherever the system puts "
                             "it)")
    parser.add_argument("--human", nargs=argparse.REMAINDER, metavar="...",
                        help="start `resonance human ...` as a child for a one-command "
                             "session (the rest of the line is its arguments; `--human "
                             "--help` lists them)")
    parser.set_defaults(run=run, outputs={"json": FILE, "trace": FILE, "record": FILE})


def human_command(arguments: list[str], stream: str) -> list[str]:
    """The command line of ``resonance human ARGUMENTS --stream STREAM`` for a session's
    publisher child."""
    return [sys.executable, "-m", "sim.cli", "human", *arguments, "--stream", stream,
            "--wait", str(HUMAN_WAIT_S)]


def start_human(arguments: list[str], stream: str) -> subprocess.Popen:
    """:func:`human_command` as a child process, with this process's LSL configuration; it
    stops when this process ends (:data:`sim.commands.human.PARENT_PID_ENV`)."""
    from sim.commands.human import PARENT_PID_ENV
    from sim.live.lsl import child_environment

    return subprocess.Popen(human_command(arguments, stream),
                            env={**child_environment(), PARENT_PID_ENV: str(os.getpid())},
                            stdout=subprocess.DEVNULL)


def stop_child(child: subprocess.Popen | None) -> None:
    """Stop a child process cleanly (terminate, then kill after 3 s)."""
    if child is None or child.poll() is not None:
        return
    child.terminate()
    try:
        child.wait(3.0)
    except subprocess.TimeoutExpired:
        child.kill()
        child.wait()


def print_report(report: dict) -> None:
    """The live figures beside their budgets (what ``live`` and ``bench live`` print)."""
    s, lat, tick = report["samples"], report["latency_ms"], report["tick_period_ms"]
    budget = report["budget_ms"]
    print(f"samples: {s['received']} received, {s['lost']} lost, {s['backward']} not "
          f"increasing, {s['dropped']} dropped as stale ({s['rate_hz']:g} Hz, {s['unit']}, "
          f"channels {', '.join(s['channels'])})")
    if s["not_recorded"]:
        print(f"  {s['not_recorded']} left out of the recording: not after the sample before")
    if lat["p50"] is not None:
        per_sample = f"{budget['per_sample']:.1f}" if budget["per_sample"] else "-"
        print(f"stream-to-command latency: p50 {lat['p50']:.2f} ms, p99 {lat['p99']:.2f} ms, "
              f"max {lat['max']:.2f} ms (budget {per_sample} ms per sample)")
    if tick["p50"] is not None:
        print(f"control tick: period p50 {tick['p50']:.2f} ms, p99 {tick['p99']:.2f} ms; "
              f"{report['deadline_misses']} deadline misses (command after the next "
              f"deadline, {report['skipped_deadlines']} of them deadlines with no tick) and "
              f"{report['overruns']} overruns (whole work after it) in "
              f"{report['ticks']} ticks (budget {budget['per_tick']:.0f} ms)")
        late, command, work = (report[key] for key in ("tick_start_lateness_ms",
                                                       "tick_command_ms", "tick_work_ms"))
        print(f"  a tick's start after its deadline: p50 {late['p50']:.2f} ms, p99 "
              f"{late['p99']:.2f} ms, max {late['max']:.2f} ms; its command after its start: "
              f"p50 {command['p50']:.2f}, p99 {command['p99']:.2f}, max {command['max']:.2f} "
              f"ms; its whole work: p50 {work['p50']:.2f}, p99 {work['p99']:.2f}, max "
              f"{work['max']:.2f} ms")
        for tick in report["missed_ticks"]:
            skipped = (f", {tick['skipped_after']} deadlines with no tick after it"
                       if tick["skipped_after"] else "")
            print(f"  {'missed' if tick['missed'] else 'overran'} at {tick['t']:.2f} s: "
                  f"started {tick['late_ms']:.2f} ms late, command at {tick['command_ms']:.2f}"
                  f" ms, work {tick['work_ms']:.2f} ms{skipped}")
    for fault in report["faults"]:
        print(f"  fault at {fault['t']:.2f} s: {fault['kind']}: {fault['detail']}")
    for m in report["movements"]:
        away = m.get("max_hand_from_rest_m")
        end = "..." if m["end"] is None else format(m["end"], ".2f")
        print(f"  movement {m['start']:.2f}-{end} s: {m['decision']}"
              + ("" if away is None else f", hand up to {away:.3f} m from rest"))
    if report.get("parked") is False:
        print("the robot's hand did not get back to rest after the session")
    if report["outcome"] is not None:
        print(f"outcome: {report['outcome']}")
    elif s["received"] == s["dropped"]:
        print("no sample reached the pipeline: nothing to judge")


def run(args) -> int:
    from dynamics.errors import DataError
    from intent.bundle import load_handover_model
    from sim.commands.evaluate import warn_unsafe_rule
    from sim.commands.human import DEFAULT_STREAM

    if args.human is not None and {"-h", "--help"} & set(args.human):
        from sim.cli import build_parser

        build_parser().parse_args(["human", "--help"])  # prints the publisher's help, exits 0
    if args.human is None and args.stream is None:
        raise DataError("give --stream NAME, or --human ... to start a publisher")
    check_gui(args.gui)
    cores = os.sched_getaffinity(0)
    if args.cpu is not None and args.cpu not in cores:
        raise DataError(f"--cpu {args.cpu}: not a core this process may run on "
                        f"({', '.join(map(str, sorted(cores)))})")
    model = load_handover_model(args.model)
    warn_unsafe_rule(model, "live")
    capture2task = root2task = None
    if args.frame is not None:
        from sim.robot.frames import read_calibration

        capture2task = read_calibration(args.frame, "capture2task")
        spec = json.loads(args.frame.read_text(encoding="utf-8"))
        root2task = read_calibration(args.frame, "root2task") if "root2task" in spec else None
    if args.sim and root2task is None:
        from sim.robot.frames import check_default_frame

        check_default_frame(model.handover_point, model.cds.slave.attractor)
    stream = args.stream or (f"{DEFAULT_STREAM}-{os.getpid()}" if args.human is not None
                             else DEFAULT_STREAM)
    return _run(args, model, stream, capture2task, root2task)


def _run(args, model, stream, capture2task, root2task) -> int:
    import numpy as np

    # The trace and the recording are opened before the stream is resolved (the scene is
    # built first, so that no sample waits for it), under temporary names beside their
    # targets, renamed into place at the first sample (sim.live.runner.staged_path): a
    # session that never found its stream, got no sample of it, refused its description or
    # was stopped before it began leaves neither behind, and an earlier one at the same
    # paths as it was.
    child = start_human(args.human, stream) if args.human is not None else None
    try:
        report = run_session(model, stream, sim=args.sim, channels=args.channels,
                             capture2task=capture2task, root2task=root2task, gui=args.gui,
                             duration_s=args.duration, timeout_s=_stream_timeout(args),
                             trace=args.trace, record=args.record, child=child,
                             rng=np.random.default_rng(0), cpu=args.cpu)
    finally:
        stop_child(child)
    print_report(report)
    begun = report["first_sample_s"] is not None
    if not begun and (args.trace is not None or args.record is not None):
        print("no sample reached the session: no trace or recording written",
              file=sys.stderr)
    if args.trace is not None and begun:
        report_trace(args.trace)
    if args.record is not None and begun:
        # Quoted for the shell, as the trace's line: it is there to be pasted.
        print(f"wrote {args.record} (replay it with: {_replay_line(args, root2task)})",
              file=sys.stderr)
    if args.json is not None:
        # A new folder is made after the session, not before: a session that fails to start
        # leaves none behind.
        write_json_report(args.json, report)
    raise_if_failed(report)
    return 0


def raise_if_failed(report: dict) -> None:
    """:class:`SessionFailed` for a session that stopped on a sample it could not take (its
    report's ``failure``), once everything of it was written."""
    if report["failure"] is not None:
        raise SessionFailed(f"the session stopped on a sample it could not take, the arm "
                            f"parked: {report['failure']}")


def _replay_line(args, root2task) -> str:
    """The command that replays ``--record``'s file (in the task frame already) as the session
    ran: through the simulated iCub when it was, standing where ``--frame``'s ``root2task``
    put it when the file has one (a file of ``capture2task`` alone is no replay's frame)."""
    words = ["resonance", "replay", str(args.model), str(args.record), "--label", "handover"]
    if args.sim:
        words.append("--sim")
        if root2task is not None:
            words += ["--frame", str(args.frame)]
    return shlex.join(words)


def _stream_timeout(args) -> float:
    """How long to wait for the stream (s): ``--timeout``, else :data:`STREAM_TIMEOUT_S`, or
    with ``--human`` :data:`HUMAN_START_TIMEOUT_S`: that publisher is the session's own
    child, which on a loaded machine can take longer than a lab's running stream to appear
    (importing, drawing its motions), and whose exit ends the wait at once."""
    if args.timeout is not None:
        return args.timeout
    return HUMAN_START_TIMEOUT_S if args.human is not None else STREAM_TIMEOUT_S


def run_session(model, stream: str, sim: bool, channels=None, capture2task=None,
                root2task=None, gui: bool = False, duration_s=None, timeout_s: float = 5.0,
                trace=None, record=None, child=None, rng=None, cpu=None) -> dict:
    """Resolve ``stream``, run a live session (see :mod:`sim.live.runner`) and return its
    report; ``child`` (a publisher process) ending ends the session ``AFTER_HUMAN_S`` later;
    ``cpu``: the one core the session runs on, its control loop, the receiver's and liblsl's
    threads (:func:`sim.live.runner.pinned_to`)."""
    import numpy as np

    from sim.live.consumer import WristReceiver
    from sim.live.runner import LiveSession, pinned_to, realtime_scheduling, staged_path
    from sim.replay.session import IdealFollower

    tracer = kit = follower = session = None
    begun = False
    staged = [] if trace is None else [staged_path(trace)]
    try:
        if trace is not None:
            from sim.trace.tracer import Tracer

            tracer = Tracer(staged[0][0])
        if sim:
            from sim.robot.config import OutcomeConfig, RobotConfig
            from sim.robot.embodiment import EmbodiedFollower, prepare_robot

            kit = prepare_robot(model, RobotConfig(), rng or np.random.default_rng(0),
                                root2task)
            # The person's hand starts where the training movements began on average.
            reference = model.leader_handover.onset_reference
            start = np.asarray(reference if reference is not None else model.handover_point)
            # A live session goes on: a taken object is given back for the next handover.
            outcomes = OutcomeConfig(give_back_after_s=LIVE_GIVE_BACK_S)
            follower = EmbodiedFollower(model, kit, float(start[2]), start,
                                        outcome_config=outcomes, gui=gui, tracer=tracer)
            follower.begin_trial("handover", keep_path=False)
            if tracer is not None:
                tracer.scene(follower)
        else:
            follower = IdealFollower(model, model.cds.slave.attractor, tracer)
        session = LiveSession(follower, tracer=tracer, record=record, staged=staged)
        try:
            with realtime_scheduling() as session.scheduling, \
                    pinned_to(cpu) as session.session_cpu:
                receiver = WristReceiver(stream, session.on_sample, session.fault, channels,
                                         capture2task, resolve_timeout_s=timeout_s,
                                         give_up=None if child is None
                                         else _child_exited(child))
                begun = True
                receiver.start()
                ended = "interrupted"
                after_child = _after_child(child)
                try:
                    ended = session.run(
                        duration_s, lambda: receiver.failure is not None or after_child(),
                        first_sample_timeout_s=timeout_s)
                except KeyboardInterrupt:
                    print("stopped", file=sys.stderr)
                finally:
                    receiver.stop()
                if receiver.failure is not None:
                    ended = "failed"
                parked = session.park()
        finally:
            session.close()
        return _session_report(session, receiver, ended, parked, stream, timeout_s, child)
    except KeyboardInterrupt:
        if not begun:
            raise InterruptedBeforeStart from None
        raise
    finally:
        if sim and follower is not None:
            follower.close()
        if kit is not None:
            kit.close()
        if tracer is not None:
            tracer.close()
        if session is None or session.first_sample_t is None:
            for path, target in staged:
                if path != target:
                    path.unlink(missing_ok=True)


def _session_report(session, receiver, ended: str, parked, stream: str, timeout_s: float,
                    child) -> dict:
    """The live JSON of a session that has ended (``ended``: what
    :meth:`sim.live.runner.LiveSession.run` returned, or ``"interrupted"``; ``parked``: what
    its :meth:`~sim.live.runner.LiveSession.park` did), or :class:`sim.live.lsl.StreamSilent`
    when no sample of ``stream`` reached it in ``timeout_s`` (s) or before the ``child``
    publisher exited."""
    from sim.live.consumer import failure_text
    from sim.live.lsl import StreamSilent

    first = session.first_sample_t
    if ended == "no sample":
        raise StreamSilent(_silence(stream, timeout_s, receiver))
    if ended == "stopped" and first is None and child is not None:
        raise StreamSilent(f"the --human publisher exited with code {child.returncode} "
                           "before its first sample")
    report = session.report(receiver)
    starts = session.figures.tick_starts
    report["ended"] = "publisher ended" if ended == "stopped" else ended
    report["failure"] = (failure_text(receiver.failure) if receiver.failure is not None
                         else None)
    report["parked"] = parked
    report["first_sample_s"] = first
    report["duration_s"] = (float(starts[-1] - session.t0 - first)
                            if starts and first is not None else 0.0)
    return report


def _silence(stream: str, timeout_s: float, receiver) -> str:
    """Why a session that found ``stream`` ended with no sample in ``timeout_s`` (s): a silent
    sender, or one whose every sample was dropped (``receiver.dropped``)."""
    if not receiver.dropped:
        return f"the LSL stream {stream!r} appeared but sent no sample within {timeout_s:g} s"
    return (f"the LSL stream {stream!r} sent no current sample within {timeout_s:g} s: all "
            f"{receiver.dropped} were stamped more than {1e3 * receiver.max_age_s:.0f} ms from "
            "this machine's clock (a sender stamping with a clock of its own?)")


def _child_exited(child: subprocess.Popen):
    """``give_up()`` for resolving the stream of the publisher ``child``: why its stream will
    never appear once it has exited (it has printed its own error), else None."""

    def give_up() -> str | None:
        if child.poll() is None:
            return None
        return f"the --human publisher exited with code {child.returncode} before its stream " \
               f"appeared"

    return give_up


def _after_child(child):
    """``should_stop()``: true ``AFTER_HUMAN_S`` after the publisher ``child`` ended (never
    without one)."""
    ended = []

    def should_stop() -> bool:
        if child is None or child.poll() is None:
            return False
        if not ended:
            ended.append(time.monotonic())
        return time.monotonic() - ended[0] > AFTER_HUMAN_S

    return should_stop
