"""sim.live's fault handling with the real liblsl on loopback: a second sender of the stream's
name, outputs of a session that never began, the watchdog closing a movement, a sender's clock
gone back, integer channels, a wrong nominal rate, stale samples counted once."""

import os
import subprocess
import sys
import threading
import time

import numpy as np

from sim.live.lsl import pylsl, wrist_stream_info
from sim.live.publisher import SETTLE_S


def _name(tag: str) -> str:
    return f"test-{tag}-{os.getpid()}-{time.monotonic_ns() % 10**6}"


def _wait_until(condition, timeout_s: float) -> bool:
    """Poll ``condition()`` every 10 ms until it holds (True) or ``timeout_s`` passes (False)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def test_a_second_sender_present_at_start_is_reported():
    """Two senders of one name: liblsl's resolver lists the second 0.5 s after the first, and
    the receiver looked for it 0.3 s only: it was never reported (6 of 6 resolves), a lab's
    leftover publisher unseen. The resolve now reads on for 1 s. Each sender in a process of
    its own, as a lab's are."""
    from sim.live.consumer import WristReceiver
    from sim.live.lsl import child_environment

    name = _name("twins")
    script = ("import sys, time; from sim.live.lsl import pylsl, wrist_stream_info; "
              "o = pylsl.StreamOutlet(wrist_stream_info(sys.argv[1], 100.0, sys.argv[2])); "
              "print('up', flush=True); time.sleep(30)")
    senders = [subprocess.Popen([sys.executable, "-c", script, name, source],
                                env=child_environment(), stdout=subprocess.PIPE, text=True)
               for source in ("A", "B")]
    try:
        for sender in senders:
            assert sender.stdout.readline().strip() == "up"
        time.sleep(1.0)  # both listed by liblsl by now
        for _ in range(3):
            faults = []
            receiver = WristReceiver(name, lambda t, p: None,
                                     lambda kind, detail, faults=faults:
                                     faults.append((kind, detail)))
            receiver.inlet.close_stream()
            other = "B" if receiver.source_id == "A" else "A"
            assert [kind for kind, _ in faults] == ["duplicate stream"], faults
            assert f"source {other!r}" in faults[0][1] and "is ignored" in faults[0][1]
    finally:
        for sender in senders:
            sender.kill()
            sender.wait()


def test_a_second_sender_that_appears_during_the_session_is_reported_once():
    """A sender of the same name started while the session runs was never looked for: the
    session's watch reports it once, within a second or two, and goes on reading the first."""
    from sim.live.consumer import WristReceiver

    name = _name("late-twin")
    first = pylsl.StreamOutlet(wrist_stream_info(name, 100.0, "first"))
    faults, received = [], []
    receiver = WristReceiver(name, lambda t, p: received.append(p),
                             lambda kind, detail: faults.append((kind, detail))).start()
    try:
        assert first.wait_for_consumers(10.0)
        time.sleep(SETTLE_S)
        assert not faults
        outlets = [first, pylsl.StreamOutlet(wrist_stream_info(name, 100.0, "second"))]
        stop = threading.Event()

        def push():
            while not stop.is_set():
                outlets[0].push_sample([0.1, -0.3, 0.8])
                outlets[1].push_sample([9.0, 9.0, 9.0])
                time.sleep(0.01)

        pusher = threading.Thread(target=push, daemon=True)
        pusher.start()
        assert _wait_until(lambda: faults, 10.0), "the second sender was never reported"
        time.sleep(1.5)  # several reads of the watch after it: still one report
        stop.set()
        pusher.join()
    finally:
        receiver.stop()
    assert [kind for kind, _ in faults] == ["duplicate stream"], faults
    assert "source 'second'" in faults[0][1]
    # Not mixed in: every sample is the first sender's.
    assert received and all(np.allclose(p, [0.1, -0.3, 0.8], atol=1e-6) for p in received)


def _fed_until_moving(session, follower, stream) -> None:
    """The samples of ``stream`` stamped to end now, fed until the gate leaves idle."""
    t0 = pylsl.local_clock() - (stream.t[-1] - stream.t[0])
    for t, position in zip(stream.t, stream.positions, strict=True):
        session.on_sample(t0 + t - stream.t[0],
                          position if np.all(np.isfinite(position)) else None)
        if follower.record.gate_phase != "idle":
            return
    raise AssertionError("the synthetic handover never left idle")


def test_a_movement_ends_when_the_watchdog_resets_the_pipeline(trained_model):
    """After ``stream lost ... gate reset`` the movement under way ended only when samples
    next came (a 10 s pause: reset at 5.86 s, the movement 4.27-14.87 s), or never (a sender
    that died: ``end`` null). It now ends at the reset, as the gate does."""
    from sim.live.publisher import synthetic_stream
    from sim.live.runner import LiveSession
    from sim.replay.session import IdealFollower

    follower = IdealFollower(trained_model, trained_model.cds.slave.attractor)
    session = LiveSession(follower)
    _fed_until_moving(session, follower, synthetic_stream("handover", 5))
    stop = threading.Event()
    runner = threading.Thread(target=session.run, args=(30.0, stop.is_set), daemon=True)
    runner.start()
    kinds = lambda: [f["kind"] for f in session.figures.faults]  # noqa: E731
    try:
        assert _wait_until(lambda: "stream lost" in kinds(), 5.0), session.figures.faults
    finally:
        stop.set()
        runner.join()
    reset = session.figures.faults[kinds().index("stream lost")]["t"]
    assert len(session.figures.movements) == 1, session.figures.movements
    assert session.figures.movements[0]["end"] == reset
    # A sender back after a stream lost resets too: the movement under way ends then.
    follower = IdealFollower(trained_model, trained_model.cds.slave.attractor)
    session = LiveSession(follower)
    _fed_until_moving(session, follower, synthetic_stream("handover", 6))
    session.fault("stream lost", "the sender vanished")
    session.fault("stream back", "from source 'again'")
    back = session.figures.faults[-1]["t"]
    assert [m["end"] for m in session.figures.movements] == [back]
