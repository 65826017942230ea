"""sim.live's fault handling with the real liblsl on loopback: a second sender of the stream's
name (never taken for the lost one come back), outputs of a session that never began, the
watchdog closing a movement, a sender's clock gone back, integer channels, a wrong nominal rate,
stale samples counted once; `resonance human`'s own source, its warning of another sender, its
stop."""

import json
import os
import re
import subprocess
import sys
import threading
import time
from contextlib import contextmanager

import numpy as np
import pytest
from _support import drop_connection_once, on_deadlines, stream_name, wait_until

from sim.live.lsl import pylsl, wrist_stream_info
from sim.live.publisher import SETTLE_S


def test_a_second_sender_present_at_start_is_reported():
    """Two senders of one name: liblsl's resolver lists the second 0.5 s after the first, and
    the receiver looked for it 0.3 s only: it was never reported (6 of 6 resolves), a lab's
    leftover publisher unseen. The resolve now reads on for 1 s. Each sender in a process of
    its own, as a lab's are."""
    from sim.live.consumer import WristReceiver
    from sim.live.lsl import child_environment

    name = stream_name("twins")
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

    name = stream_name("late-twin")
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
            # At the 100 Hz both declare (a sleep of 10 ms after each push sent 75 Hz on a
            # loaded machine: a rate mismatch reported beside the twin).
            for _ in on_deadlines(100.0, stop=stop.is_set):
                outlets[0].push_sample([0.1, -0.3, 0.8])
                outlets[1].push_sample([9.0, 9.0, 9.0])

        pusher = threading.Thread(target=push, daemon=True)
        pusher.start()
        assert wait_until(lambda: faults, 10.0), "the second sender was never reported"
        time.sleep(1.5)  # several reads of the watch after it: still one report
        stop.set()
        pusher.join()
    finally:
        receiver.stop()
    assert [kind for kind, _ in faults] == ["duplicate stream"], faults
    assert "source 'second'" in faults[0][1]
    # Not mixed in: every sample is the first sender's.
    assert received and all(np.allclose(p, [0.1, -0.3, 0.8], atol=1e-6) for p in received)


def _sender_stopped_at_first_probe(monkeypatch, name: str, then: str,
                                   resume_after_s: float | None = None):
    """A sender of the wrist stream ``name`` in a process of its own, which runs the Python
    statement ``then`` (its outlet ``o``) once its stream is up, stopped (SIGSTOP) at the
    receiver's first clock probe and, with ``resume_after_s`` (s), let go on after it.
    Returns the sender and the list that gets the first probe's time (``time.monotonic``)."""
    import signal

    from sim.live.lsl import child_environment

    script = ("import sys, time; from sim.live.lsl import pylsl, wrist_stream_info; "
              "o = pylsl.StreamOutlet(wrist_stream_info(sys.argv[1], 100.0, sys.argv[1])); "
              "print('up', flush=True); " + then)
    sender = subprocess.Popen([sys.executable, "-c", script, name], env=child_environment(),
                              stdout=subprocess.PIPE, text=True)
    time_correction, probed = pylsl.StreamInlet.time_correction, []

    def held_up(inlet, *args, **kwargs):
        if not probed:
            probed.append(time.monotonic())
            os.kill(sender.pid, signal.SIGSTOP)
            if resume_after_s is not None:
                threading.Timer(resume_after_s, os.kill, (sender.pid, signal.SIGCONT)).start()
        return time_correction(inlet, *args, **kwargs)

    monkeypatch.setattr(pylsl.StreamInlet, "time_correction", held_up)
    return sender, probed


def test_a_sender_held_up_as_the_receiver_connects_is_connected_not_refused(monkeypatch):
    """A sender held up for a second as the receiver connected (a busy machine; in the live
    tests an outlet in the test's own process, beside a session's real-time threads, one run
    in 12) answered too few of liblsl's first wave of clock-synchronisation probes, and the
    next wave comes 2 s after the first: the receiver, waiting 2 s for the offset, refused the
    stream as "vanished while connecting", though it was there. The offset is waited for over
    three waves now. The sender in a process of its own, stopped (SIGSTOP) for 1 s from the
    receiver's first clock probe."""
    from sim.live.consumer import WristReceiver

    name = stream_name("held-up")
    sender, probed = _sender_stopped_at_first_probe(
        monkeypatch, name, "t0 = time.monotonic(); "
        "[(time.sleep(max(0.0, t0 + k / 100 - time.monotonic())), "
        "o.push_sample([0.1, -0.3, 0.8])) for k in range(3000)]", resume_after_s=1.0)
    received, faults = [], []
    try:
        assert sender.stdout.readline().strip() == "up"
        receiver = WristReceiver(name, lambda t, p: received.append(p),
                                 lambda kind, detail: faults.append(kind))
        synced_s = time.monotonic() - probed[0]
        receiver.start()
        try:
            assert wait_until(lambda: len(received) > 20, 5.0), f"{len(received)} arrived"
        finally:
            receiver.stop()
    finally:
        sender.kill()
        sender.wait()
    # The first wave went unanswered (else this shows nothing): the offset came with a later.
    assert synced_s > 2.0
    assert "stream lost" not in faults, faults
    np.testing.assert_allclose(received[-1], [0.1, -0.3, 0.8], atol=1e-6)


def test_a_sender_that_answers_no_clock_probe_is_refused_as_such_not_as_vanished(monkeypatch):
    """A sender found and connected to whose clock offset never came (held up, or a firewall
    that passes its data but not liblsl's UDP time probes) was refused as "vanished while
    connecting", though it was there. The sender in a process of its own, stopped (SIGSTOP)
    from the receiver's first clock probe for longer than the (here shortened) wait."""
    import signal

    import sim.live.consumer as consumer
    from sim.live.lsl import StreamNotFound

    name = stream_name("no-offset")
    sender, _ = _sender_stopped_at_first_probe(monkeypatch, name, "time.sleep(60)")
    monkeypatch.setattr(consumer, "CLOCK_SYNC_S", 0.6)
    try:
        assert sender.stdout.readline().strip() == "up"
        with pytest.raises(StreamNotFound) as refused:
            consumer.WristReceiver(name, lambda t, p: None, lambda kind, detail: None)
    finally:
        os.kill(sender.pid, signal.SIGCONT)
        sender.kill()
        sender.wait()
    message = str(refused.value)
    assert "vanished" not in message
    assert "clock-offset" in message and "0.6 s" in message and name in message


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
        assert wait_until(lambda: "stream lost" in kinds(), 5.0), session.figures.faults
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


def _previous_outputs(tmp_path):
    """A trace and a recording of an earlier session, and their bytes."""
    trace, record = tmp_path / "t.rrd", tmp_path / "r.csv"
    trace.write_bytes(b"an earlier session's trace")
    record.write_text("t,leader_x,leader_y,leader_z\n0.0,0.1,-0.3,0.8\n")
    return trace, record, {trace: trace.read_bytes(), record: record.read_bytes()}


@pytest.mark.parametrize("how", ["not found", "silent", "refused"])
def test_a_session_that_never_began_leaves_earlier_outputs_as_they_were(small_model, tmp_path,
                                                                        capsys, how):
    """A session that did not begin (its stream not found, silent, or refused) truncated an
    existing ``--record`` to its header and replaced an existing ``--trace`` by an empty one:
    an earlier session's outputs at the same paths were lost. They are now written under a
    temporary name beside their target and renamed into place at the first sample."""
    from intent.bundle import save_handover_model
    from sim.cli import main

    model = save_handover_model(tmp_path / "m.npz", small_model)
    trace, record, before = _previous_outputs(tmp_path)
    name = stream_name("never")
    outlet = None if how == "not found" else pylsl.StreamOutlet(
        wrist_stream_info(name, 120.0, name))
    argv = ["live", str(model), "--stream", name, "--timeout", "0.5", "--trace", str(trace),
            "--record", str(record)] + (["--channels", "a", "b", "c"] if how == "refused"
                                        else [])
    assert main(argv) == 2
    del outlet
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert {path: path.read_bytes() for path in before} == before
    # Nothing else left behind: no temporary file.
    assert sorted(path.name for path in tmp_path.iterdir()) == ["m.npz", "r.csv", "t.rrd"]


def test_a_session_that_began_replaces_earlier_outputs_and_leaves_no_temporary_file(
        small_model, tmp_path):
    """The other side of the test above: once the first sample came the outputs are the
    session's, a recording of every sample and a trace that reads back."""
    import rerun.chunk

    from intent.bundle import save_handover_model
    from sim.cli import main
    from sim.live.publisher import WristStream, publish

    model = save_handover_model(tmp_path / "m.npz", small_model)
    trace, record, _ = _previous_outputs(tmp_path)
    name = stream_name("again")
    wrist = np.asarray(small_model.handover_point) + [0.0, -0.2, 0.0]
    n = 360
    stream = WristStream(np.arange(n) / 120.0, np.tile(wrist, (n, 1)))
    threading.Thread(target=publish, args=(stream, name, name), kwargs={"wait_s": 10.0},
                     daemon=True).start()
    report = tmp_path / "s.json"
    assert main(["live", str(model), "--stream", name, "--duration", "1.5", "--trace",
                 str(trace), "--record", str(record), "--json", str(report)]) == 0
    lines = record.read_text().splitlines()
    samples = json.loads(report.read_text())["samples"]
    # Every sample the pipeline saw (a sample dropped as stale, stamped more than 200 ms
    # before it arrived, is counted received but never reaches it: the test's publisher
    # thread held up that long on a loaded machine).
    seen = samples["received"] - samples["dropped"] - samples["not_recorded"]
    assert lines[0] == "t,leader_x,leader_y,leader_z" and len(lines) == seen + 1 > 100
    assert sum(1 for _ in rerun.chunk.RrdReader(trace).stream()) > 10
    assert sorted(path.name for path in tmp_path.iterdir()) == ["m.npz", "r.csv", "s.json",
                                                                "t.rrd"]


def test_an_output_no_file_can_be_made_in_is_refused_before_the_work(small_model, tmp_path,
                                                                     capsys):
    """``live --json /proc/x.json`` ran the whole session and failed writing its figures, and
    ``train -o /proc/m.npz`` trained for nothing: the up-front check asked ``os.access``,
    which passes everything for root, as these machines run. A file is now made and removed
    in the folder first; /proc takes none, even from root."""
    from intent.bundle import save_handover_model
    from sim.cli import main
    from sim.commands.demo import SHIPPED_DATASET

    model = save_handover_model(tmp_path / "m.npz", small_model)
    for argv in (["live", str(model), "--stream", stream_name("never"), "--timeout", "5", "--json",
                  "/proc/x.json"], ["train", str(SHIPPED_DATASET), "-o", "/proc/m.npz"]):
        start = time.monotonic()
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "/proc: no file can be made in the folder" in err[0], err
        assert time.monotonic() - start < 3.0  # before the 5 s wait for the stream


@contextmanager
def _receiving(outlet, name: str, on_sample, on_fault, **options):
    """A receiver of ``name`` started and connected to ``outlet``, stopped on leaving."""
    from sim.live.consumer import WristReceiver

    receiver = WristReceiver(name, on_sample, on_fault, **options).start()
    try:
        assert outlet.wait_for_consumers(10.0), "the receiver never connected"
        time.sleep(SETTLE_S)
        yield receiver
    finally:
        receiver.stop()


def _push_at(outlet, stamps, skip=()) -> None:
    """Push one wrist sample at each of ``stamps`` (LSL clock, s) when it comes, stamped so
    (the stamp's offset from its push time: ``stamps`` minus the schedule), but for the
    indices in ``skip`` (samples the sender lost)."""
    start = pylsl.local_clock()
    for k, stamp in enumerate(stamps):
        deadline = start + 0.01 * k
        while pylsl.local_clock() < deadline:
            time.sleep(0.001)
        if k not in skip:
            outlet.push_sample([0.1, -0.3, 0.8], start + stamp)


def test_a_clock_gone_back_less_than_the_filters_tolerance_is_reported():
    """A sender's clock gone back by 40 ms (under the filter's 50 ms, which restarts it) was
    counted in ``backward`` and its samples left out of the recording, with no fault at all:
    now it is reported (``clock back``), once for the run."""
    name = stream_name("back")
    outlet = pylsl.StreamOutlet(wrist_stream_info(name, 100.0, name))
    faults = []
    with _receiving(outlet, name, lambda t, p: None,
                    lambda kind, detail: faults.append((kind, detail))) as receiver:
        _push_at(outlet, [0.01 * k - (0.04 if k >= 15 else 0.0) for k in range(30)])
        assert wait_until(lambda: receiver.received == 30, 5.0), receiver.received
    assert receiver.backward == 1
    assert [kind for kind, _ in faults] == ["clock back"], faults
    assert "stamped 30 ms before the one before it" in faults[0][1]


def _integer_info(name: str, fmt, unit: str):
    info = pylsl.StreamInfo(name, "MoCap", 3, 100.0, fmt, name)
    channels = info.desc().append_child("channels")
    for label, kind in zip(("x", "y", "z"), ("PositionX", "PositionY", "PositionZ"),
                           strict=True):
        channel = channels.append_child("channel")
        channel.append_child_value("label", label)
        channel.append_child_value("type", kind)
        channel.append_child_value("unit", unit)
    return info


def test_integer_channels_in_metres_are_refused():
    """An int32 stream declared in metres was read (a wrist of (0, 0, 1): whole metres cannot
    hold one); it is now refused with one line. Integers in millimetres or centimetres read
    as before."""
    from sim.live.lsl import StreamRefused, stream_layout

    for fmt in (pylsl.cf_int8, pylsl.cf_int16, pylsl.cf_int32, pylsl.cf_int64):
        with pytest.raises(StreamRefused, match=r"sends integers .* in meters: whole metres"):
            stream_layout(_integer_info(stream_name("int"), fmt, "meters"))
    for unit, scale in (("millimeters", 0.001), ("cm", 0.01)):
        assert stream_layout(_integer_info(stream_name("int"), pylsl.cf_int32, unit)).scale == scale


def test_a_wrong_nominal_rate_is_reported_and_samples_are_lost_at_the_real_one():
    """A stream declared at 1000 Hz that sends 100 Hz counted nine samples lost in every
    interval (5985 lost of 856 received), and said nothing of the rate. The rate is measured
    over the first intervals: a nominal rate off it is reported once, and lost samples are
    counted at the measured rate."""
    name = stream_name("rate")
    outlet = pylsl.StreamOutlet(wrist_stream_info(name, 1000.0, name))
    faults = []
    with _receiving(outlet, name, lambda t, p: None,
                    lambda kind, detail: faults.append((kind, detail))) as receiver:
        _push_at(outlet, [0.01 * k for k in range(60)], skip=range(45, 50))
        assert wait_until(lambda: receiver.received == 55, 5.0), receiver.received
    assert receiver.lost == 5
    assert [kind for kind, _ in faults] == ["rate mismatch"], faults
    assert "declares 1000 Hz, sends 100 Hz" in faults[0][1]


def test_samples_dropped_as_stale_are_not_also_counted_lost():
    """Samples dropped as stale (a burst delivered late) were counted twice: dropped, and
    lost in the gap they left (76 dropped, 76 lost). Each is counted once; a gap of samples
    never sent is still lost."""
    name = stream_name("stale-lost")
    outlet = pylsl.StreamOutlet(wrist_stream_info(name, 100.0, name))
    with _receiving(outlet, name, lambda t, p: None, lambda kind, detail: None) as receiver:
        _push_at(outlet, [0.01 * k - (5.0 if 30 <= k < 40 else 0.0) for k in range(60)],
                 skip=range(50, 53))
        assert wait_until(lambda: receiver.received == 57, 5.0), receiver.received
    assert receiver.dropped == 10 and receiver.lost == 3


def test_a_burst_at_connection_does_not_decide_the_rate():
    """The rate was the median of a connection's first 20 intervals: 13 samples 1 ms apart
    (a backlog) then 100 Hz read as 1000 Hz, a false ``rate mismatch``, and every later
    interval counted as nine samples lost. It is measured over a second at least, and lost
    samples are never counted above the nominal rate."""
    name = stream_name("burst")
    outlet = pylsl.StreamOutlet(wrist_stream_info(name, 100.0, name))
    faults = []
    with _receiving(outlet, name, lambda t, p: None,
                    lambda kind, detail: faults.append(kind)) as receiver:
        for k in range(13):
            outlet.push_sample([0.1, -0.3, 0.8], pylsl.local_clock() - 0.02 + 0.001 * k)
        _push_at(outlet, [0.01 * k for k in range(150)], skip=range(100, 103))
        assert wait_until(lambda: receiver.received == 160, 5.0), receiver.received
    assert "rate mismatch" not in faults, faults
    assert receiver.lost == 3


def test_outputs_that_are_not_regular_files_are_written_in_place(tmp_path):
    """A recording or trace was staged beside its target and renamed over it at the first
    sample: a link was replaced by a file (its target unchanged), a FIFO or a device
    (``--record /dev/null`` as root) by a regular file. A link is written through, the rest
    in place; hidden files left by a process that no longer runs are removed; the output
    check no longer waits on a FIFO for a reader."""

    from sim.commands.outputs import output_file
    from sim.live.runner import SampleRecorder, staged_path

    real = tmp_path / "real.csv"
    real.write_text("old\n")
    link = tmp_path / "link.csv"
    link.symlink_to(real)
    recorder = SampleRecorder(link)
    recorder.write(0.0, [0.1, 0.2, 0.3])
    recorder.commit()
    recorder.close()
    assert link.is_symlink() and real.read_text().startswith("t,leader_x")
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    assert staged_path(fifo) == (fifo, fifo)
    assert output_file(fifo) == fifo  # returns at once (it waited for a reader before)
    left = tmp_path / ".x.csv.999999999.partial"  # no such process
    left.write_text("")
    mine = tmp_path / f".x.csv.{os.getpid()}.partial"
    assert staged_path(tmp_path / "x.csv") == (mine, tmp_path / "x.csv")
    assert not left.exists()


def test_a_lost_stream_is_not_replaced_by_the_sender_reported_as_another():
    """The session's sender vanished while a second sender of the name, reported as ignored
    ("a leftover or second sender? Stop it"), went on: the search for the lost stream took
    the first stream found, that second sender, and drove the robot with another person's
    motions. It now waits, says so once, and takes the lost stream's source back."""
    from sim.live.consumer import WristReceiver

    name = stream_name("twin-back")
    first = pylsl.StreamOutlet(wrist_stream_info(name, 100.0, "first"))
    faults, received = [], []
    receiver = WristReceiver(name, lambda t, p: received.append(p),
                             lambda kind, detail: faults.append((kind, detail)), retry_s=0.2)
    assert receiver.source_id == "first"
    receiver.start()
    outlets = {"first": first, "second": pylsl.StreamOutlet(wrist_stream_info(name, 100.0,
                                                                                "second"))}
    at = {"first": [0.1, -0.3, 0.8], "second": [0.5, 0.5, 0.5]}
    stop = threading.Event()

    def push():
        while not stop.is_set():
            for source, outlet in list(outlets.items()):
                outlet.push_sample(at[source])
            time.sleep(0.01)

    pusher = threading.Thread(target=push, daemon=True)
    pusher.start()
    kinds = lambda: [kind for kind, _ in faults]  # noqa: E731
    try:
        assert first.wait_for_consumers(10.0)
        assert wait_until(lambda: "duplicate stream" in kinds(), 10.0), faults
        del outlets["first"]
        del first
        assert wait_until(lambda: "stream lost" in kinds(), 10.0), faults
        assert wait_until(lambda: kinds().count("duplicate stream") == 2, 10.0), faults
        waiting = faults[kinds().index("duplicate stream", kinds().index("stream lost"))][1]
        assert "source 'second'" in waiting and "not read" in waiting
        assert "waiting for source 'first'" in waiting
        time.sleep(1.0)  # searched again several times: said once, still not taken
        assert kinds().count("duplicate stream") == 2 and "stream back" not in kinds()
        count = len(received)
        outlets["first"] = pylsl.StreamOutlet(wrist_stream_info(name, 100.0, "first"))
        assert wait_until(lambda: "stream back" in kinds(), 10.0), faults
        assert "source 'first'" in faults[kinds().index("stream back")][1]
        assert wait_until(lambda: len(received) > count + 5, 10.0)
    finally:
        stop.set()
        pusher.join()
        receiver.stop()
    # The second sender's samples never reached the pipeline.
    assert received and all(np.allclose(p, at["first"], atol=1e-6) for p in received)


def test_human_warns_of_another_sender_and_is_a_source_of_its_own():
    """Two ``resonance human`` of one name on one machine were one source (NAME@host): a
    session could not tell them apart, and took the second for the first come back. Each
    is now a source of its own, and one started beside another sender says so."""
    from sim.live.lsl import child_environment

    name = stream_name("human-twin")
    leftover = pylsl.StreamOutlet(wrist_stream_info(name, 100.0, "leftover"))
    human = subprocess.Popen([sys.executable, "-m", "sim.cli", "human", "--synthetic",
                              "handover", "--stream", name, "--wait", "0"],
                             env=child_environment(), stderr=subprocess.PIPE, text=True)
    try:
        sources = set()
        resolver = pylsl.ContinuousResolver(prop="name", value=name)
        assert wait_until(lambda: sources.update(i.source_id() for i in resolver.results())
                          or len(sources) == 2, 20.0), sources
        _, err = human.communicate(timeout=60)
    finally:
        human.kill()
        del leftover
    (ours,) = sources - {"leftover"}
    assert ours.startswith(f"{name}@") and ours.endswith(f":{human.pid}")
    assert (f"resonance human: warning: another stream named {name!r} is published (source "
            "'leftover'") in err, err


def test_human_stopped_by_sigterm_says_so_with_exit_code_130():
    """Every command stopped by Ctrl-C or SIGTERM ends with exit code 130 (README): `human`
    stopped by SIGTERM said it had pushed its samples and ended with 0, as if done."""
    import signal

    from sim.live.lsl import child_environment

    name = stream_name("human-term")
    human = subprocess.Popen([sys.executable, "-m", "sim.cli", "human", "--synthetic", "place",
                              "--stream", name, "--loop"],
                             env=child_environment(), stderr=subprocess.PIPE, text=True)
    try:
        resolver = pylsl.ContinuousResolver(prop="name", value=name)
        assert wait_until(lambda: resolver.results(), 20.0)
        human.send_signal(signal.SIGTERM)
        _, err = human.communicate(timeout=30)
    finally:
        human.kill()
    assert human.returncode == 130
    assert re.search(r"pushed \d+ samples \(stopped\)", err), err


def test_a_connection_lost_beside_a_second_sender_is_opened_again():
    """A connection dropped while its sender went on, beside a second sender reported as
    ignored: the lost stream was passed over in every search while that second one was
    found, and the session held for ever, "waiting for source 'first'" that was there."""
    from sim.live.consumer import RECONNECT_RESOLVE_S, WristReceiver

    name = stream_name("hiccup-twin")
    outlets = [pylsl.StreamOutlet(wrist_stream_info(name, 100.0, "first"))]
    faults, stop = [], threading.Event()
    receiver = WristReceiver(name, lambda t, p: None,
                             lambda kind, detail: faults.append((kind, detail)), retry_s=0.2)
    receiver.start()
    outlets.append(pylsl.StreamOutlet(wrist_stream_info(name, 100.0, "second")))

    def push():
        while not stop.is_set():
            for outlet in outlets:
                outlet.push_sample([0.1, -0.3, 0.8])
            time.sleep(0.01)

    pusher = threading.Thread(target=push, daemon=True)
    pusher.start()
    kinds = lambda: [kind for kind, _ in faults]  # noqa: E731
    try:
        assert wait_until(lambda: "duplicate stream" in kinds(), 10.0), faults
        drop_connection_once(receiver)
        assert wait_until(lambda: "stream back" in kinds(), RECONNECT_RESOLVE_S + 5.0), faults
    finally:
        stop.set()
        pusher.join()
        receiver.stop()
    assert "source 'first'" in faults[kinds().index("stream back")][1]
