"""``resonance human (TRIAL.csv... | --synthetic handover|place|session)``: publish a person's
wrist as an LSL stream (see :mod:`sim.live.publisher`)."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

from sim.commands.arguments import rate_hz, seconds_or_zero, seed, stream_name

#: Set by ``resonance live --human`` for its child: the session's process id (see
#: :func:`_stops_with_parent`).
PARENT_PID_ENV = "RESONANCE_PARENT_PID"

DEFAULT_STREAM = "motor-resonance-wrist"


def register(subparsers) -> None:
    parser = subparsers.add_parser("human", help="publish a wrist as an LSL MoCap stream")
    parser.add_argument("trials", type=Path, nargs="*", metavar="TRIAL.csv",
                        help="recorded trials, played back to back")
    parser.add_argument("--synthetic", choices=("handover", "place", "session"),
                        help="fresh motions from the generator (a session: place, pick up, "
                             "hand over)")
    parser.add_argument("--seed", type=seed, default=None,
                        help="seed of the synthetic partner (default: a fresh one, printed)")
    parser.add_argument("--stream", type=stream_name, default=DEFAULT_STREAM, metavar="NAME",
                        help=f"the stream's name (default {DEFAULT_STREAM})")
    parser.add_argument("--rate", type=rate_hz, default=None, metavar="HZ",
                        help="resample to this rate (default: the recording's)")
    parser.add_argument("--loop", action="store_true", help="repeat until stopped")
    parser.add_argument("--wait", type=seconds_or_zero, default=0.0, metavar="S",
                        help="wait up to S seconds for a consumer before the first sample "
                             "(default: publish at once, as a capture system does)")
    parser.set_defaults(run=run)


def _stream(args):
    import numpy as np

    from dynamics.errors import DataError
    from sim.data.recordings import read_trial, trial_id_from
    from sim.live.publisher import synthetic_stream, trials_stream

    if bool(args.trials) == bool(args.synthetic):
        raise DataError("give trial files or --synthetic handover|place|session (one of them)")
    if args.synthetic:
        seed = args.seed if args.seed is not None else int(
            np.random.SeedSequence().entropy % 2**31)
        print(f"synthetic {args.synthetic}, seed {seed}", file=sys.stderr)
        stream = synthetic_stream(args.synthetic, seed)
    else:
        # The stream's rate is the recording's (the median step between its samples): the
        # reader refuses a trial of fewer than two leader samples.
        trials = [read_trial(path, trial_id_from(path.stem, "trial"), "handover", "human")
                  for path in args.trials]
        stream = trials_stream(trials, any_rates=args.rate is not None)
    if args.rate is not None:
        stream = stream.resampled(args.rate)
    return stream


def _stops_with_parent(parent: str | None) -> bool:
    """A child of a live session (its process id in ``parent``) is sent SIGTERM when that
    process ends, however it ends (killed, crashed: Linux's ``PR_SET_PDEATHSIG``), so that it
    does not publish on with no one to stop it; false if the parent has already gone."""
    if parent is None:
        return True
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)
    # The parent may have gone before the request: then this process has been re-parented.
    return str(os.getppid()) == parent


def _warn_of_another_sender(name: str, source: str) -> None:
    """Say on stderr, once, if another stream of ``name`` is listed within
    :data:`sim.live.lsl.SECOND_SENDER_S` of this one's start (a leftover sender: a session
    would read only one of the two), watched in a thread of its own."""
    import threading
    import time

    from sim.live.lsl import SECOND_SENDER_S, pylsl

    def watch() -> None:
        resolver = pylsl.ContinuousResolver(prop="name", value=name)
        time.sleep(SECOND_SENDER_S)
        others = [info for info in resolver.results() if info.source_id() != source]
        for info in others:
            print(f"resonance human: warning: another stream named {name!r} is published "
                  f"(source {info.source_id()!r} on {info.hostname()}): a session reads only "
                  "one of the two; stop it or give another --stream", file=sys.stderr,
                  flush=True)

    threading.Thread(target=watch, name="another-sender", daemon=True).start()


def run(args) -> int:
    from sim.live.publisher import publish

    stream = _stream(args)
    stopping = []
    # A parent stopping this child (terminate) ends it cleanly, like Ctrl-C.
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
    if not _stops_with_parent(os.environ.get(PARENT_PID_ENV)):
        stopping.append(True)
    # One source per process: two senders of one name on one machine are told apart (and a
    # session does not take the other for this one come back).
    source = f"{args.stream}@{os.uname().nodename}:{os.getpid()}"
    _warn_of_another_sender(args.stream, source)
    print(f"publishing {args.stream!r} (MoCap, 3 x float32, metres): {stream.t.size} samples "
          f"at {stream.rate_hz:.1f} Hz, {stream.t[-1] - stream.t[0]:.1f} s"
          f"{', looping' if args.loop else ''}", file=sys.stderr, flush=True)
    pushed = publish(stream, args.stream, source, loop=args.loop, stop=lambda: bool(stopping),
                     wait_s=args.wait)
    print(f"pushed {pushed} samples{' (stopped)' if stopping else ''}", file=sys.stderr)
    # Stopped by SIGTERM (a parent's, a supervisor's): 130, as every command stopped so.
    return 130 if stopping else 0
