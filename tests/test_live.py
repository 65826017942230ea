"""sim.live with the real liblsl on loopback: stream discovery and layout, millimetres converted,
the watchdog with a publisher that stops and restarts, a publisher killed mid-handover, the
recording of a killed consumer, the recording replaying to the live decisions, no stream, a
--human child that fails."""

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager

import numpy as np
import pytest
from _support import drop_connection_once, on_deadlines, stream_name, wait_until

from sim.live.lsl import pylsl, wrist_stream_info
from sim.live.publisher import DRAIN_S, SETTLE_S, WristStream, publish, synthetic_stream


@contextmanager
def _receiving(outlet, name: str, on_sample, on_fault, **options):
    """A :class:`sim.live.consumer.WristReceiver` of ``name`` started and connected to
    ``outlet`` (the burst of its clock synchronisation settled), stopped on leaving."""
    from sim.live.consumer import WristReceiver

    receiver = WristReceiver(name, on_sample, on_fault, **options).start()
    try:
        assert outlet.wait_for_consumers(10.0), "the receiver never connected"
        time.sleep(SETTLE_S)
        yield receiver
    finally:
        receiver.stop()


def _publish_in_thread(stream: WristStream, name: str, **kwargs) -> threading.Thread:
    thread = threading.Thread(target=publish, args=(stream, name, name), kwargs=kwargs,
                              daemon=True)
    thread.start()
    return thread


def _still(position, seconds: float, rate: float = 120.0) -> WristStream:
    n = int(seconds * rate)
    return WristStream(np.arange(n) / rate, np.tile(position, (n, 1)))


def test_no_stream_is_a_one_line_error_with_exit_code_2(small_model, tmp_path, capsys):
    from intent.bundle import save_handover_model
    from sim.cli import main

    model = save_handover_model(tmp_path / "m.npz", small_model)
    trace, record = tmp_path / "t.rrd", tmp_path / "r.csv"
    assert main(["live", str(model), "--stream", stream_name("nobody"), "--timeout", "0.5",
                 "--trace", str(trace), "--record", str(record)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no LSL stream named" in err[0] and "within 0.5 s" in err[0]
    # A lab's own sender started with liblsl's default configuration is found only at times.
    assert "a sender started without the same one may not be found" in err[0]
    # Once left behind, an empty trace and a recording of its header alone.
    assert not trace.exists() and not record.exists()
    # A core the process may not run on, before anything is resolved.
    cores = sorted(os.sched_getaffinity(0))
    assert main(["live", str(model), "--stream", stream_name("nobody"), "--cpu",
                 str(cores[-1] + 1)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--cpu {cores[-1] + 1}: not a core this process may run on" in err[0]


def test_a_live_sessions_json_and_recording_go_into_new_folders(small_model, tmp_path, capsys):
    """``live --json NEW/r.json`` ran the whole session and then failed on the missing folder,
    its figures lost, and ``--record NEW/s.csv`` failed before the session; ``--trace`` and
    ``replay --json`` make theirs."""
    from intent.bundle import save_handover_model
    from sim.cli import main

    model = save_handover_model(tmp_path / "m.npz", small_model)
    name = stream_name("folders")
    wrist = np.asarray(small_model.handover_point) + [0.0, -0.2, 0.0]
    _publish_in_thread(_still(wrist, 4.0), name, wait_s=10.0)
    report, record = tmp_path / "new" / "r.json", tmp_path / "other" / "s.csv"
    assert main(["live", str(model), "--stream", name, "--duration", "3", "--json",
                 str(report), "--record", str(record)]) == 0
    samples = json.loads(report.read_text())["samples"]
    lines = record.read_text().splitlines()
    # Every sample the pipeline saw is recorded. A sample dropped as stale (stamped more than
    # 200 ms before it arrived: this test's publisher thread held up that long on a loaded
    # machine) is counted received but never reaches the pipeline, nor the recording.
    seen = samples["received"] - samples["dropped"] - samples["not_recorded"]
    assert seen > 0 and lines[0] == "t,leader_x,leader_y,leader_z"
    assert len(lines) == seen + 1
    # The recording named, with the command that replays it (the report said nothing of it).
    assert (f"wrote {record} (replay it with: resonance replay {model} {record} --label "
            "handover)") in capsys.readouterr().err


def test_a_recording_that_cannot_be_written_stops_the_session_saying_why(small_model, tmp_path,
                                                                         capsys, monkeypatch):
    """A recording's write that failed (a full disk) on the receiver's thread killed that
    thread with a traceback; the session went on, read the silence as ``stream stalled`` and
    ``stream lost``, ran its whole duration and ended with exit code 0. Now it stops on the
    sample, says why in one line (exit code 2) and in the JSON, the arm parked."""
    from intent.bundle import save_handover_model
    from sim.cli import main
    from sim.live.runner import SampleRecorder

    model = save_handover_model(tmp_path / "m.npz", small_model)
    name = stream_name("disk-full")
    wrist = np.asarray(small_model.handover_point) + [0.0, -0.2, 0.0]
    _publish_in_thread(_still(wrist, 8.0), name, wait_s=10.0)
    write, written = SampleRecorder.write, []

    def full_disk(recorder, t, position):
        if len(written) == 30:
            raise OSError(28, "No space left on device", str(recorder.path))
        written.append(t)
        write(recorder, t, position)

    monkeypatch.setattr(SampleRecorder, "write", full_disk)
    report, record = tmp_path / "r.json", tmp_path / "s.csv"
    started = time.monotonic()
    assert main(["live", str(model), "--stream", name, "--duration", "6", "--json",
                 str(report), "--record", str(record)]) == 2
    assert time.monotonic() - started < 5.0  # not the whole duration
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert (f"error: the session stopped on a sample it could not take, the arm parked: "
            f"{record}: No space left on device") in err
    figures = json.loads(report.read_text())
    assert figures["ended"] == "failed"
    assert figures["failure"] == f"{record}: No space left on device"
    kinds = [fault["kind"] for fault in figures["faults"]]
    assert "receiver failed" in kinds and "stream lost" not in kinds
    # What was written before stays, every line of it.
    assert len(record.read_text().splitlines()) == len(written) + 1


def _late_outlet(name: str, wrist, delay_s: float, seconds: float, offset_s: float = 0.0,
                 rate: float = 120.0) -> threading.Thread:
    """A stream that appears at once and sends its first sample ``delay_s`` (s) after its
    consumer subscribed, then ``seconds`` of ``wrist`` (m) stamped ``offset_s`` (s) off this
    machine's clock, as a lab's outlet started before its capture."""

    def send():
        outlet = pylsl.StreamOutlet(wrist_stream_info(name, rate, name))
        if not outlet.wait_for_consumers(20.0):
            return
        time.sleep(delay_s)
        start = pylsl.local_clock()
        for k in range(int(seconds * rate)):
            deadline = start + k / rate
            while pylsl.local_clock() < deadline:
                time.sleep(0.001)
            outlet.push_sample(list(map(float, wrist)), deadline + offset_s)
        time.sleep(DRAIN_S)

    thread = threading.Thread(target=send, daemon=True)
    thread.start()
    return thread


def test_live_duration_counts_from_the_first_sample(small_model, tmp_path):
    """``live --duration 8`` counted from the session's start, the wait for the stream and its
    first sample included: with ``--human`` on a loaded machine the session got 6 s of
    samples, one whose first sample came later than the duration got none. The session now
    lasts ``--duration`` from its first sample (``first_sample_s``, ``duration_s``)."""
    from intent.bundle import save_handover_model
    from sim.cli import main

    model = save_handover_model(tmp_path / "m.npz", small_model)
    name = stream_name("late")
    wrist = np.asarray(small_model.handover_point) + [0.0, -0.2, 0.0]
    _late_outlet(name, wrist, delay_s=2.5, seconds=5.0)
    out = tmp_path / "r.json"
    assert main(["live", str(model), "--stream", name, "--duration", "1.5", "--json",
                 str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["first_sample_s"] > 2.5
    assert report["duration_s"] == pytest.approx(1.5, abs=0.05)
    # 1.5 s of a 120 Hz stream (a wrong count from the start: none).
    assert 150 <= report["samples"]["received"] <= 190


@pytest.mark.parametrize("offset_s, says", [
    (None, r"the LSL stream '.*' appeared but sent no sample within 1 s$"),
    (-10.0, r"sent no current sample within 1 s: all \d+ were stamped more than 200 ms from")])
def test_a_stream_that_sends_nothing_usable_ends_live_with_one_line(small_model, tmp_path,
                                                                    capsys, offset_s, says):
    """A stream that appeared and then sent nothing, or only samples stamped 10 s off this
    machine's clock, kept ``live`` (without ``--duration``) running until Ctrl-C with
    nothing to say but a fault. After ``--timeout`` with no sample it now stops: exit 2, one
    line naming why, and no trace or recording left behind."""
    from intent.bundle import save_handover_model
    from sim.cli import main

    model = save_handover_model(tmp_path / "m.npz", small_model)
    name = stream_name("silent")
    wrist = np.asarray(small_model.handover_point)
    _late_outlet(name, wrist, delay_s=30.0 if offset_s is None else 0.3, seconds=3.0,
                 offset_s=offset_s or 0.0)
    trace, record = tmp_path / "t.rrd", tmp_path / "r.csv"
    assert main(["live", str(model), "--stream", name, "--timeout", "1", "--trace",
                 str(trace), "--record", str(record)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(says, err[0]), err
    assert not trace.exists() and not record.exists()


def test_a_refused_stream_leaves_no_trace_or_recording(small_model, tmp_path, capsys):
    """``live --channels a b c --trace T --record R`` of a stream without those labels ended
    with its one-line error but left an empty trace and a recording of its header alone, as
    a stream never found did before item 60."""
    from intent.bundle import save_handover_model
    from sim.cli import main

    model = save_handover_model(tmp_path / "m.npz", small_model)
    name = stream_name("refused")
    outlet = pylsl.StreamOutlet(wrist_stream_info(name, 120.0, name))
    trace, record = tmp_path / "t.rrd", tmp_path / "r.csv"
    assert main(["live", str(model), "--stream", name, "--channels", "a", "b", "c",
                 "--trace", str(trace), "--record", str(record)]) == 2
    del outlet
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "has no channel labelled 'a'" in err[0], err
    assert not trace.exists() and not record.exists()


def test_a_session_stopped_while_waiting_for_its_stream_stops_at_once_and_leaves_nothing(
        small_model, tmp_path):
    """SIGTERM (or Ctrl-C) of ``live --stream NAME --timeout 30`` while it waited for the
    stream was handled only when liblsl's one 30 s resolve returned, and then left an empty
    trace and a recording of its header alone. The wait now reads one continuous resolver
    every 50 ms, and a session stopped before it began keeps neither file."""
    from intent.bundle import save_handover_model
    from sim.live.lsl import child_environment

    model = save_handover_model(tmp_path / "m.npz", small_model)
    trace, record = tmp_path / "t.rrd", tmp_path / "r.csv"
    session = subprocess.Popen([sys.executable, "-m", "sim.cli", "live", str(model),
                                "--stream", stream_name("never"), "--timeout", "30", "--trace",
                                str(trace), "--record", str(record)],
                               env=child_environment(), stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, text=True)
    try:
        # Its recording under a temporary name until a first sample (none comes).
        assert wait_until(lambda: any(tmp_path.glob(".r.csv.*.partial")), 30.0), \
            "the session never set up"
        time.sleep(1.0)  # resolving by now
        session.send_signal(signal.SIGTERM)
        # Well under the 30 s resolve it used to wait out; loose enough for a loaded machine.
        _, err = session.communicate(timeout=10.0)
    finally:
        session.kill()
        session.wait()
    assert session.returncode == 130
    assert err.strip().splitlines() == ["resonance live: interrupted"]
    assert sorted(path.name for path in tmp_path.iterdir()) == ["m.npz"]


def test_human_publishes_a_trial_file_named_as_a_lab_names_its_files(tmp_path):
    """``human "Übergabe (1).csv"`` was refused as an invalid trial id (only spaces were
    replaced); its id is now the file name made safe, as replay and the importers make it."""
    import argparse

    from sim.commands.human import _stream

    trial = tmp_path / "Übergabe (1).csv"
    trial.write_text("t,leader_x,leader_y,leader_z\n0,0.1,0.2,0.3\n0.01,0.1,0.2,0.3\n")
    stream = _stream(argparse.Namespace(trials=[trial], synthetic=None, seed=None, rate=None))
    assert stream.t.size == 2


def test_a_one_sample_trial_and_an_empty_stream_name_are_one_line_errors(tmp_path, capsys):
    """``human`` of a one-sample trial was a ValueError traceback (its rate NaN) and
    ``--stream ''`` liblsl's RuntimeError; ``live --stream ''`` silently resolved the default
    name instead."""
    from sim.cli import main

    one = tmp_path / "one.csv"
    one.write_text("t,leader_x,leader_y,leader_z\n0,0.1,0.2,0.3\n")
    two = tmp_path / "two.csv"
    two.write_text("t,leader_x,leader_y,leader_z\n0,0.1,0.2,0.3\n0.01,0.1,0.2,0.3\n")
    for command, says in (
            (["human", str(one)], f"{one}, line 2, field 'leader_x': one leader sample"),
            (["human", str(two), "--stream", ""], "argument --stream: a stream needs a name"),
            (["live", str(tmp_path / "m.npz"), "--stream", " "],
             "argument --stream: a stream needs a name")):
        try:
            code = main(command)
        except SystemExit as stopped:  # the parser's refusal
            code = stopped.code
        assert code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert says in err[-1] and not any("Traceback" in line for line in err), err


def test_a_human_child_slow_to_start_is_waited_for(small_model, tmp_path, monkeypatch):
    """On a loaded machine the --human publisher can take longer than the 5 s a lab's stream
    is given to appear (it imports, then draws its motions): the session then ended with
    exit code 2, no stream. Its own child is waited for until it publishes or exits."""
    from intent.bundle import save_handover_model
    from sim.cli import main
    from sim.commands import live
    from sim.live.lsl import child_environment

    model = save_handover_model(tmp_path / "m.npz", small_model)
    report = tmp_path / "live.json"

    def start_late(arguments, stream):
        return subprocess.Popen(["sh", "-c", 'sleep 6 && exec "$@"', "late",
                                 *live.human_command(arguments, stream)],
                                env=child_environment(), stdout=subprocess.DEVNULL)

    monkeypatch.setattr(live, "start_human", start_late)
    assert main(["live", str(model), "--json", str(report), "--human", "--synthetic",
                 "handover", "--seed", "2"]) == 0
    assert json.loads(report.read_text())["samples"]["received"] > 100


@pytest.mark.parametrize("human", [["--synthetic", "bogus"], ["missing.csv"]])
def test_a_human_child_that_fails_ends_live_at_once_with_its_own_error(small_model, tmp_path,
                                                                     capfd, monkeypatch,
                                                                     human):
    """The child publisher's error, then one line of the parent's, as soon as the child has
    exited: not after the resolve timeout (60 s here), and not that no stream appeared."""
    from intent.bundle import save_handover_model
    from sim.cli import main
    from sim.commands import live

    model = save_handover_model(tmp_path / "m.npz", small_model)
    exited_at, start_human = [], live.start_human

    def start_and_watch(arguments, stream):
        child = start_human(arguments, stream)

        def watch():
            # The child's exit, seen without reaping it (the command polls it, and may reap
            # it first: a wait here then raised "no child processes" and saw nothing).
            while True:
                try:
                    with open(f"/proc/{child.pid}/status") as status:
                        if "zombie" in status.read():
                            break
                except FileNotFoundError:
                    break
                time.sleep(0.005)
            exited_at.append(time.monotonic())

        threading.Thread(target=watch, daemon=True).start()
        return child

    monkeypatch.setattr(live, "start_human", start_and_watch)
    capfd.readouterr()
    assert main(["live", str(model), "--timeout", "60", "--human", *human]) == 2
    returned_at = time.monotonic()
    assert exited_at and returned_at - exited_at[0] < 2.0
    err = capfd.readouterr().err.strip().splitlines()
    assert err[-1] == ("resonance live: error: the --human publisher exited with code 2 "
                       "before its stream appeared")
    assert err[-2].startswith("resonance human: error: ")
    assert not any("no LSL stream" in line for line in err)


def test_a_human_child_that_exits_before_its_first_sample_is_an_error(small_model, tmp_path,
                                                                      capsys, monkeypatch):
    """A ``--human`` publisher whose stream appeared but which exited before sending a sample
    (a crash, a kill) ended the session with exit code 0 and "no sample reached the
    pipeline", as if it had been a session; it is now one line and exit code 2."""
    from intent.bundle import save_handover_model
    from sim.cli import main
    from sim.commands import live
    from sim.live.lsl import child_environment

    model = save_handover_model(tmp_path / "m.npz", small_model)
    script = ("import sys, time; from sim.live.lsl import pylsl, wrist_stream_info; "
              "o = pylsl.StreamOutlet(wrist_stream_info(sys.argv[1], 120.0, sys.argv[1])); "
              "o.wait_for_consumers(30.0); time.sleep(0.5); sys.exit(3)")
    monkeypatch.setattr(live, "start_human", lambda arguments, stream: subprocess.Popen(
        [sys.executable, "-c", script, stream], env=child_environment()))
    record = tmp_path / "r.csv"
    assert main(["live", str(model), "--record", str(record), "--human", "--synthetic",
                 "handover"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["resonance live: error: the --human publisher exited with code 3 before "
                   "its first sample"]
    assert not record.exists()


def test_a_stream_is_found_within_a_second_while_waits_stay_interruptible():
    """The wait for a ``--human`` child's stream (``give_up`` set) was made of separate
    resolves of 0.2 s, and liblsl answered for most streams here only after 0.5 s: two of
    three streams were never found (``live --human`` waited out its 60 s on them, or found
    its child's by luck). One continuous resolver, read every 50 ms, finds each at once."""
    from sim.live.lsl import resolve_named

    names = [stream_name(f"find{k}") for k in range(3)]
    outlets = [pylsl.StreamOutlet(wrist_stream_info(name, 120.0, name)) for name in names]
    for name in names:
        start = time.monotonic()
        info, notes = resolve_named(name, 5.0, give_up=lambda: None)
        assert info.name() == name and not notes
        assert time.monotonic() - start < 2.0
    del outlets


def test_a_millimetre_stream_with_extra_channels_is_read_by_label_in_metres():
    name = stream_name("mm")
    info = pylsl.StreamInfo(name, "MoCap", 6, 100.0, pylsl.cf_float32, name)
    channels = info.desc().append_child("channels")
    for label, kind in zip(("head_x", "head_y", "head_z", "RWrist_x", "RWrist_y", "RWrist_z"),
                           ("PositionX", "PositionY", "PositionZ") * 2, strict=True):
        channel = channels.append_child("channel")
        channel.append_child_value("label", label)
        channel.append_child_value("type", kind)
        channel.append_child_value("unit", "millimeters")
    outlet = pylsl.StreamOutlet(info)
    received, faults = [], []
    with _receiving(outlet, name, lambda t, p: received.append(p),
                    lambda kind, detail: faults.append(kind),
                    channels=("RWrist_x", "RWrist_y", "RWrist_z")) as receiver:
        for k in range(50):
            outlet.push_sample([1.0, 2.0, 3.0, 100.0 + k, -250.0, 900.0])
            time.sleep(0.005)
        assert wait_until(lambda: len(received) == 50, 5.0), f"{len(received)} of 50 arrived"
    assert receiver.layout.unit == "millimeters" and receiver.layout.indices == (3, 4, 5)
    # Pushed every 5 ms, not at the 100 Hz declared: a rate mismatch, rightly.
    assert set(faults) <= {"rate mismatch"}
    np.testing.assert_allclose(received[-1], [0.149, -0.25, 0.9], atol=1e-6)


@pytest.mark.parametrize("offset_s, says", [(float("nan"), r"stamped nan"),
                                             (float("inf"), r"stamped inf"),
                                             (-5.0, r"stamped 50\d\d ms before this machine's"),
                                             (100.0, r"stamped (99\d{3}|100000) ms after")])
def test_samples_whose_timestamps_cannot_be_trusted_are_dropped_and_reported(offset_s, says):
    """A sample stamped NaN killed the receiver's thread (a traceback, then the session took
    it for a silent stream); one stamped 5 s ago moved the robot toward where the hand was.
    Now each is dropped before the pipeline, the first of the run reported, and the current
    samples after them used again."""

    name = stream_name("stale")
    outlet = pylsl.StreamOutlet(wrist_stream_info(name, 100.0, name))
    received, faults = [], []
    with _receiving(outlet, name, lambda t, p: received.append(t),
                    lambda kind, detail: faults.append((kind, detail))) as receiver:
        for k in on_deadlines(200.0, 30):
            now = pylsl.local_clock()
            stamp = now + offset_s if 10 <= k < 20 else now
            outlet.push_sample([0.1, -0.3, 0.8], stamp)
        assert wait_until(lambda: receiver.received == 30, 5.0), \
            f"{receiver.received} of 30 arrived"
    assert len(received) == 20 and receiver.dropped == 10
    assert all(abs(t - pylsl.local_clock()) < 5.0 for t in received)
    # The stamp's age is read when the sample arrives: a few ms after it was pushed.
    assert len(faults) == 1 and faults[0][0] == "stale samples"
    assert re.search(says, faults[0][1]), faults[0][1]


def test_duplicate_samples_are_counted_and_reported_once_per_run():
    """A sender pushing every sample twice (two outlets' worth, a resend) had each second
    copy dropped by the pipeline, and nothing said so but a count in the JSON."""

    name = stream_name("twice")
    outlet = pylsl.StreamOutlet(wrist_stream_info(name, 100.0, name))
    faults = []
    with _receiving(outlet, name, lambda t, p: None,
                    lambda kind, detail: faults.append((kind, detail))) as receiver:
        for k in range(30):
            stamp = pylsl.local_clock()
            # Every sample twice for the first ten, then once for 1.2 s, then twice again.
            for _ in range(2 if k < 10 or k >= 20 else 1):
                outlet.push_sample([0.1, -0.3, 0.8], stamp)
            time.sleep(0.12 if 10 <= k < 20 else 0.005)
        assert wait_until(lambda: receiver.received == 50, 5.0), \
            f"{receiver.received} of 50 arrived"
    assert receiver.backward == 20
    # Pushed every 5 ms or 120 ms, not at the 100 Hz declared: a rate mismatch, rightly.
    faults = [(kind, detail) for kind, detail in faults if kind != "rate mismatch"]
    assert [kind for kind, _ in faults] == ["duplicate samples"] * 2, faults
    assert "as the one before it: dropped by the pipeline" in faults[0][1]


def test_a_connection_lost_to_a_sender_still_there_is_opened_again():
    """A ``LostError`` from a sender still publishing (its connection dropped, not the sender)
    left the session at rest for good: the search for a sender passed the lost stream over
    every time. It is passed over in the first search only, and then opened again."""
    from sim.live.consumer import RECONNECT_RESOLVE_S, WristReceiver

    name = stream_name("hiccup")
    outlet = pylsl.StreamOutlet(wrist_stream_info(name, 100.0, name))
    faults, stop = [], threading.Event()

    def push():
        # At the 100 Hz declared (a sleep of 10 ms after each push is slower: under load, a
        # rate mismatch beside the faults this test expects).
        for _ in on_deadlines(100.0, stop=stop.is_set):
            outlet.push_sample([0.1, -0.3, 0.8])

    receiver = WristReceiver(name, lambda t, p: None,
                             lambda kind, detail: faults.append(kind)).start()
    pusher = threading.Thread(target=push, daemon=True)
    pusher.start()
    try:
        assert wait_until(lambda: receiver.received > 20, 10.0)
        drop_connection_once(receiver)
        assert wait_until(lambda: "stream back" in faults, RECONNECT_RESOLVE_S + 5.0), faults
        before = receiver.received
        assert wait_until(lambda: receiver.received > before + 20, 5.0)
    finally:
        stop.set()
        pusher.join()
        receiver.stop()
    assert faults == ["stream lost", "stream back"]


def test_an_unknown_channel_label_lists_the_streams_channels():
    from dynamics.errors import MotorResonanceError
    from sim.live.consumer import WristReceiver

    name = stream_name("labels")
    outlet = pylsl.StreamOutlet(wrist_stream_info(name, 120.0, name))  # noqa: F841
    with pytest.raises(MotorResonanceError, match=r"no channel labelled 'hand_x'; its channels: "
                                                  r"wrist_x, wrist_y, wrist_z"):
        WristReceiver(name, print, print, channels=("hand_x", "hand_y", "hand_z"))


def test_a_text_stream_and_a_channel_named_twice_are_refused():
    """A stream of text reached the receiver's thread, where a sample that is not a number
    raised (a traceback; the session then reported the stream lost); a stream of seven
    untyped channels had its first three read as the wrist; ``--channels wrist_x wrist_x
    wrist_z`` read one channel as two axes."""
    from dynamics.errors import MotorResonanceError
    from sim.live.consumer import WristReceiver

    name = stream_name("text")
    text = pylsl.StreamOutlet(pylsl.StreamInfo(name, "Markers", 3, 100.0,  # noqa: F841
                                               pylsl.cf_string, name))
    with pytest.raises(MotorResonanceError, match=r"sends text \(channel format string\); a "
                                                  r"wrist needs numeric channels"):
        WristReceiver(name, print, print)
    # A rigid body's quaternion and position, no channel typed: the first three channels
    # (the quaternion's) were read as the wrist.
    name = stream_name("body")
    info = pylsl.StreamInfo(name, "MoCap", 7, 100.0, pylsl.cf_float32, name)
    channels = info.desc().append_child("channels")
    for label in ("qx", "qy", "qz", "qw", "x", "y", "z"):
        channels.append_child("channel").append_child_value("label", label)
    body = pylsl.StreamOutlet(info)  # noqa: F841
    with pytest.raises(MotorResonanceError, match=r"has 7 channels and 0 typed as positions: "
                                                  r"which are the wrist\? Give --channels X Y "
                                                  r"Z among qx, qy, qz, qw, x, y, z"):
        WristReceiver(name, print, print)
    name = stream_name("twice")
    outlet = pylsl.StreamOutlet(wrist_stream_info(name, 120.0, name))  # noqa: F841
    with pytest.raises(MotorResonanceError, match=r"wrist_x, wrist_x, wrist_z: each axis needs "
                                                  r"a channel of its own"):
        WristReceiver(name, print, print, channels=("wrist_x", "wrist_x", "wrist_z"))


def test_a_refused_stream_is_not_left_open(monkeypatch):
    """A stream whose layout was refused (``StreamRefused``) raised out of
    ``WristReceiver.__init__`` with the inlet it had opened still open, and held by the
    error's traceback. Now the inlet is closed and let go of before the error."""
    import weakref

    from sim.live.consumer import WristReceiver
    from sim.live.lsl import StreamRefused

    opened, closed = [], []
    open_inlet, close_stream = WristReceiver._open, pylsl.StreamInlet.close_stream

    def opening(info):
        inlet = open_inlet(info)
        opened.append(weakref.ref(inlet))
        return inlet

    def closing(inlet):
        closed.append(weakref.ref(inlet))
        close_stream(inlet)

    monkeypatch.setattr(WristReceiver, "_open", staticmethod(opening))
    monkeypatch.setattr(pylsl.StreamInlet, "close_stream", closing)
    name = stream_name("closed")
    outlet = pylsl.StreamOutlet(wrist_stream_info(name, 120.0, name))  # noqa: F841
    with pytest.raises(StreamRefused, match="each axis needs a channel of its own") as refused:
        WristReceiver(name, print, print, channels=("wrist_x", "wrist_x", "wrist_z"))
    assert len(opened) == 1 and closed == opened
    # Not kept alive by the error (its traceback, held here, has the receiver's frame).
    assert refused.traceback and opened[0]() is None


def test_an_inlet_whose_sender_vanishes_while_it_opens_is_closed(monkeypatch):
    """An inlet whose clock offset never came (the sender gone while it was opened) was left
    open behind the error, at the first connection as at every reconnection; it is now
    closed before the error."""
    from sim.live import consumer
    from sim.live.consumer import WristReceiver
    from sim.live.lsl import resolve_named

    closed = []
    close_stream = pylsl.StreamInlet.close_stream

    def timing_out(inlet, timeout):
        time.sleep(timeout)  # as liblsl waits before it gives up
        raise pylsl.util.TimeoutError("the sender vanished")

    monkeypatch.setattr(consumer, "CLOCK_SYNC_S", 0.3)

    def closing(inlet):
        closed.append(inlet)
        close_stream(inlet)

    monkeypatch.setattr(pylsl.StreamInlet, "time_correction", timing_out)
    monkeypatch.setattr(pylsl.StreamInlet, "close_stream", closing)
    name = stream_name("vanishing")
    outlet = pylsl.StreamOutlet(wrist_stream_info(name, 120.0, name))  # noqa: F841
    info, _ = resolve_named(name, 5.0, give_up=lambda: None)
    with pytest.raises(pylsl.util.TimeoutError):
        WristReceiver._open(info)
    assert len(closed) == 1


def test_a_stream_that_returns_with_another_layout_is_read_afresh_or_refused():
    """A restarted sender was read with the first one's layout: in millimetres where it had
    sent metres, a wrist 1000 times too far; with two channels, at its first sample an
    IndexError in the receiver's thread. Now its layout is read again: the two channels are
    reported and skipped, the millimetres converted."""
    from sim.live.consumer import WristReceiver

    name = stream_name("relayout")
    received, faults = [], []
    kinds = lambda: [kind for kind, _ in faults]  # noqa: E731
    first = _publish_in_thread(_still([0.1, -0.3, 0.8], 0.1, rate=100.0), name, wait_s=10.0)
    receiver = WristReceiver(name, lambda t, p: received.append(p),
                             lambda kind, detail: faults.append((kind, detail))).start()
    try:
        first.join()
        assert wait_until(lambda: "stream lost" in kinds(), 10.0), faults
        assert len(received) == 10
        pair = pylsl.StreamOutlet(pylsl.StreamInfo(name, "MoCap", 2, 100.0, pylsl.cf_float32,
                                                   f"{name}-pair"))
        assert wait_until(lambda: "stream refused" in kinds(), 20.0), faults
        del pair
        mm = pylsl.StreamOutlet(wrist_stream_info(name, 100.0, f"{name}-mm",
                                                  unit="millimeters"))
        assert mm.wait_for_consumers(20.0), faults
        time.sleep(SETTLE_S)
        for _ in on_deadlines(200.0, 10):
            mm.push_sample([100.0, -300.0, 800.0])
        assert wait_until(lambda: len(received) == 20, 5.0), f"{len(received)} of 20"
        time.sleep(DRAIN_S)
    finally:
        receiver.stop()
    np.testing.assert_allclose(received[-1], [0.1, -0.3, 0.8], atol=1e-6)
    assert kinds() == ["stream lost", "stream refused", "stream back"], faults
    assert "has 2 channels; a wrist needs 3" in faults[1][1]
    assert faults[2][1].endswith("now read as channels wrist_x, wrist_y, wrist_z in millimeters")
    assert receiver.layout.unit == "millimeters"


def test_the_watchdog_holds_rests_and_resumes_when_a_publisher_stops_and_restarts(small_model):
    from sim.live.consumer import WristReceiver
    from sim.live.runner import LiveSession
    from sim.replay.session import IdealFollower

    name = stream_name("restart")
    first = _publish_in_thread(_still([0.17, -0.3, 0.78], 1.0), name, wait_s=10.0)
    follower = IdealFollower(small_model, small_model.cds.slave.attractor)
    session = LiveSession(follower)
    receiver = WristReceiver(name, session.on_sample, session.fault).start()
    faults = session.figures.faults

    def index_of(kind: str, detail_start: str = "") -> int | None:
        """The index of the first fault of ``kind`` whose detail starts so, or None."""
        return next((i for i, f in enumerate(faults)
                     if f["kind"] == kind and f["detail"].startswith(detail_start)), None)

    # Bounded by events, not by a fixed session length: how long liblsl takes to find a
    # stream again varies by seconds on a loaded machine.
    stop = threading.Event()
    try:
        runner = threading.Thread(target=session.run, args=(60.0, stop.is_set), daemon=True)
        runner.start()
        first.join()
        assert wait_until(lambda: index_of("stream lost", "no current sample") is not None,
                           10.0), \
            "the watchdog never rested the hand"
        second = _publish_in_thread(_still([0.17, -0.3, 0.78], 2.0), name, wait_s=20.0)
        second.join()
        assert wait_until(lambda: index_of("stream resumed") is not None, 10.0), \
            "the session never resumed"
    finally:
        stop.set()
        receiver.stop()
    runner.join()
    # The sender vanishes (the receiver reports it); 200 ms after its last sample the hand
    # holds, 1 s after it rests; the restarted sender is found again and the session resumes.
    # The receiver's report and the watchdog's run on two threads: only each one's order holds.
    vanished, back = index_of("stream lost", "the sender"), index_of("stream back")
    stalled, rested = index_of("stream stalled"), index_of("stream lost", "no current sample")
    resumed = index_of("stream resumed")
    assert None not in (vanished, back, stalled, rested, resumed), faults
    assert stalled < rested < back < resumed and vanished < back
    assert faults[rested]["t"] - faults[stalled]["t"] == pytest.approx(0.8, abs=0.15)
    assert receiver.received == 120 + 240  # every sample of both publishers


@pytest.mark.parametrize("bad", ["nan", "millimetres"])
def test_samples_without_a_usable_wrist_let_the_gate_go_rest_and_are_reported(small_model, bad):
    """Samples that keep arriving without a finite wrist (or, streamed in millimetres declared
    as metres, hundreds of metres away) kept the watchdog content, and nothing was reported;
    now they are stepped as missing, the gate's letting go is reported, and after 1 s the hand
    rests and the pipeline resets, as for a silent stream; a usable wrist resumes it."""
    from sim.live.runner import LiveSession
    from sim.replay.session import IdealFollower

    follower = IdealFollower(small_model, small_model.cds.slave.attractor)
    session = LiveSession(follower)
    faults = session.figures.faults
    wrist = np.asarray(small_model.handover_point) + [0.0, -0.2, 0.0]
    wrong = np.full(3, np.nan) if bad == "nan" else 1000.0 * wrist
    kinds = lambda: [f["kind"] for f in faults]  # noqa: E731
    stop = threading.Event()
    runner = threading.Thread(target=session.run, args=(30.0, stop.is_set), daemon=True)
    seen = []

    def feed(position, until, timeout_s: float = 10.0) -> bool:
        """Samples at 100 Hz (the test's own stream) until ``until()`` holds."""
        deadline = time.monotonic() + timeout_s
        while not until():
            if time.monotonic() > deadline:
                return False
            session.on_sample(pylsl.local_clock(), None if bad == "nan" and position is wrong
                              else position)
            # The control thread's watchdog may have reset the pipeline (no record) since.
            record = follower.record
            if record is not None:
                seen.append(record.raw)
            time.sleep(0.01)
        return True

    try:
        start = len(seen)
        assert feed(wrist, lambda: len(seen) - start >= 20)
        runner.start()
        assert feed(wrong, lambda: "stream lost" in kinds()), faults
        assert feed(wrist, lambda: "stream resumed" in kinds()), faults
    finally:
        stop.set()
        runner.join()
    assert "stream stalled" not in kinds(), faults  # samples arrived all along
    expected = ["wrist missing", "stream lost", "stream resumed"]
    if bad == "millimetres":
        expected.insert(0, "wrist out of range")
    assert kinds() == expected, faults
    assert faults[kinds().index("stream lost")]["detail"].startswith("no usable wrist for 1 s")
    lost, missing = (faults[kinds().index(k)]["t"] for k in ("stream lost", "wrist missing"))
    assert lost - missing == pytest.approx(1.0 - small_model.gate.stream_timeout_s, abs=0.15)
    # The pipeline never saw the wrong positions: each was stepped as missing.
    assert not any(np.all(np.isfinite(raw)) and np.linalg.norm(raw) > 10.0 for raw in seen)


def test_an_occluded_wrist_holds_the_hand_as_a_silent_stream_does(small_model):
    """Samples without a wrist (the marker occluded for 0.45 s mid-reach, within the gate's
    0.5 s) kept the commands applied: the simulated iCub went on 7 cm toward the person's
    hand on the filter's coasting prediction, while a stream silent as long held it after 50
    ms. Now the hand holds from ``command_fresh_s`` without a measured wrist, and follows
    again when one comes back."""
    from sim.live.runner import LiveSession, WatchdogConfig
    from sim.replay.session import IdealFollower

    holds = []

    class Watched(IdealFollower):
        def live_command(self, wrist, hold=False, guard=None):
            holds.append((pylsl.local_clock(), hold))
            super().live_command(wrist, hold, guard)

    session = LiveSession(Watched(small_model, small_model.cds.slave.attractor))
    stop = threading.Event()
    runner = threading.Thread(target=session.run, args=(30.0, stop.is_set), daemon=True)
    wrist = np.asarray(small_model.handover_point) + [0.0, -0.2, 0.0]
    fresh = WatchdogConfig().command_fresh_s

    def feed(position, seconds: float) -> tuple[float, float]:
        start = pylsl.local_clock()
        while pylsl.local_clock() - start < seconds:
            session.on_sample(pylsl.local_clock(), position)
            time.sleep(0.008)
        return start, pylsl.local_clock()

    runner.start()
    try:
        feed(wrist, 0.3)
        occluded = feed(None, 0.3)
        back = feed(wrist, 0.2)
    finally:
        stop.set()
        runner.join()
    during = [hold for t, hold in holds if occluded[0] + fresh + 0.02 < t < occluded[1]]
    before = [hold for t, hold in holds if t < occluded[0]]
    after = [hold for t, hold in holds if back[0] + 0.03 < t < back[1]]
    assert during and all(during), holds
    assert before and not any(before) and after and not any(after)
    assert not any(f["kind"] == "stream stalled" for f in session.figures.faults)


def test_a_sender_back_within_the_watchdogs_second_does_not_keep_the_old_engagement(
        trained_model):
    """A sender that vanished and was back before the watchdog's 1 s (a capture program
    restarted quickly, or another one of the same name) went on with the engagement and
    evidence of the movement before it; now its return resets the pipeline."""
    from sim.live.runner import LiveSession
    from sim.replay.session import IdealFollower

    follower = IdealFollower(trained_model, trained_model.cds.slave.attractor)
    session = LiveSession(follower)
    stream = synthetic_stream("handover", 5)
    t0 = pylsl.local_clock()
    engaged_at = None
    for k, (t, position) in enumerate(zip(stream.t, stream.positions, strict=True)):
        session.on_sample(t0 + t - stream.t[0],
                          position if np.all(np.isfinite(position)) else None)
        if follower.record.engaged:
            engaged_at = k
            break
    assert engaged_at is not None, "the synthetic handover never engaged"
    session.fault("stream lost", "the sender vanished")
    session.fault("stream back", "from source 'again'")
    assert follower.record is None and follower.state.gate.phase == "idle"
    # The rest of the movement is a new one: observed again from its first sample, not engaged.
    k = engaged_at + 1
    session.on_sample(t0 + stream.t[k] - stream.t[0] + 0.5, stream.positions[k])
    assert follower.record.gate_phase in ("idle", "observing") and not follower.record.engaged


def test_a_live_trace_has_the_evidence_thresholds_beside_the_evidence(small_model, tmp_path):
    """The live trace had ``plots/evidence/S`` but not the thresholds its blueprint and the
    docs put beside it (a replay's trace has them)."""
    import rerun.chunk

    from sim.live.runner import LiveSession
    from sim.replay.session import IdealFollower
    from sim.trace import paths
    from sim.trace.tracer import Tracer

    wrist = np.asarray(small_model.handover_point) + [0.0, -0.2, 0.0]
    with Tracer(tmp_path / "live.rrd") as tracer:
        session = LiveSession(IdealFollower(small_model, small_model.cds.slave.attractor,
                                            tracer), tracer=tracer)
        t0 = pylsl.local_clock()
        for k in range(12):
            session.on_sample(t0 + k / 120.0, wrist)
        session.close()
    values = {paths.UPPER: [], paths.LOWER: [], paths.EVIDENCE: []}
    for chunk in rerun.chunk.RrdReader(tmp_path / "live.rrd").stream():
        entity = str(chunk.entity_path).lstrip("/")
        if entity in values:
            column = next(c for c in chunk.to_record_batch().schema.names if "Scalar" in c)
            values[entity] += [v[0] for v in chunk.to_record_batch().column(column).to_pylist()]
    assert len(values[paths.EVIDENCE]) == 12
    assert values[paths.UPPER] == [small_model.recognizer.upper] * 2
    assert values[paths.LOWER] == [small_model.recognizer.lower] * 2


def test_a_publisher_killed_mid_handover_leaves_the_robot_at_rest(trained_model):
    from sim.commands.live import start_human
    from sim.live.consumer import WristReceiver
    from sim.live.runner import LiveSession
    from sim.robot.config import RobotConfig
    from sim.robot.embodiment import EmbodiedFollower, prepare_robot

    name = stream_name("killed")
    child = start_human(["--synthetic", "handover", "--seed", "5"], name)
    kit = prepare_robot(trained_model, RobotConfig(), np.random.default_rng(0))
    start = trained_model.leader_handover.onset_reference
    follower = EmbodiedFollower(trained_model, kit, float(start[2]), start)
    follower.begin_trial("handover", keep_path=False)
    session = LiveSession(follower)
    engaged = []

    def on_sample(t, position):
        session.on_sample(t, position)
        engaged.append(follower.record.engaged)

    receiver = WristReceiver(name, on_sample, session.fault).start()
    try:
        # Until 1.5 s after the watchdog has reset the pipeline (how long the stream takes to
        # be found varies by most of a second), at most 10 s.
        reset_at = []

        def reset():
            if any(engaged) and follower.record is None and not reset_at:
                reset_at.append(time.monotonic())
            return bool(reset_at) and time.monotonic() - reset_at[0] > 1.5

        runner = threading.Thread(target=session.run, args=(10.0, reset), daemon=True)
        runner.start()
        deadline = time.monotonic() + 8.0
        while not any(engaged) and time.monotonic() < deadline:
            time.sleep(0.01)
        os.kill(child.pid, signal.SIGKILL)
        runner.join()
    finally:
        receiver.stop()
        child.wait()
        follower.close()
        kit.close()
    assert any(engaged), "the synthetic handover never engaged"
    kinds = [fault["kind"] for fault in session.figures.faults]
    assert "stream stalled" in kinds and "stream lost" in kinds
    assert follower.record is None  # the pipeline was reset
    np.testing.assert_allclose(follower.controller.target, follower.controller.rest_position,
                               atol=1e-6)
    # Every tick is timed at its command, sent before the physics that follow it.
    command = np.asarray(session.figures.tick_command)
    work = np.asarray(session.figures.tick_work)
    busy = work > 5e-4  # the ticks that ran the robot (not those before the first sample)
    assert command.size == work.size and busy.sum() > 200 and np.all(command <= work)
    assert np.mean(command[busy] < work[busy]) > 0.9  # stamped at the command, not the end


def test_a_session_stopped_mid_reach_parks_the_robots_hand_at_rest(trained_model):
    """A session ended while the robot reached for the person's hand (``--duration``,
    Ctrl-C, SIGTERM) left the arm where it was, out toward the person, in the simulated world
    and in the trace. Now :meth:`LiveSession.park` resets the pipeline and brings the hand
    back to rest within 3 s before the session closes."""
    from sim.commands.live import start_human, stop_child
    from sim.live.consumer import WristReceiver
    from sim.live.runner import PARKED_M, LiveSession
    from sim.robot.config import RobotConfig
    from sim.robot.embodiment import EmbodiedFollower, prepare_robot

    name = stream_name("park")
    child = start_human(["--synthetic", "handover", "--seed", "5"], name)
    kit = prepare_robot(trained_model, RobotConfig(), np.random.default_rng(0))
    start = trained_model.leader_handover.onset_reference
    follower = EmbodiedFollower(trained_model, kit, float(start[2]), start)
    follower.begin_trial("handover", keep_path=False)
    rest = follower.controller.rest_position
    events = []

    class Events:
        """What a tracer is sent (the event log only)."""

        def coupling(self, kind):
            pass

        def thresholds(self, t, upper, lower):
            pass

        def event(self, t, text, level="INFO"):
            events.append(text)

    session = LiveSession(follower, tracer=Events())
    away = lambda: float(np.linalg.norm(follower.scene.robot.hand_position() - rest))  # noqa: E731
    try:
        receiver = WristReceiver(name, session.on_sample, session.fault,
                                 resolve_timeout_s=60.0).start()
        try:
            # Ends on the reach; the length only bounds a session that never reaches (the
            # stream can take seconds to be found on a loaded machine).
            ended = session.run(40.0, lambda: away() > 0.08)
        finally:
            receiver.stop()
        out = away()
        parked = session.park()
        left = away()
    finally:
        stop_child(child)
        follower.close()
        kit.close()
    assert ended == "stopped" and out > 0.08
    assert parked is True and follower.record is None
    np.testing.assert_allclose(follower.controller.target, rest, atol=1e-6)
    assert left < PARKED_M
    assert events[-1] == "session over: the hand goes back to rest"  # in the trace's log


def test_a_session_stopped_while_both_hands_hold_the_object_is_not_parked_mid_transfer(
        trained_model):
    """A session ended while the robot and the person both held the object (the robot's hand
    closed on it, the person not yet let go) was reported parked on park's second tick: the
    controller holds the target still during a joint hold and the hand was within 1 cm of it,
    so the JSON said ``parked: true`` with the arm out toward the person mid-transfer. Now
    park counts only a hand at rest, or a taken object carried back, and ticks on meanwhile:
    the person lets go, the robot carries the object back (or gives it back and rests)."""
    from sim.commands.live import LIVE_GIVE_BACK_S, _session_report, start_human, stop_child
    from sim.live.consumer import WristReceiver
    from sim.live.runner import PARKED_M, LiveSession
    from sim.robot.config import OutcomeConfig, RobotConfig
    from sim.robot.embodiment import EmbodiedFollower, prepare_robot

    name = stream_name("joint")
    child = start_human(["--synthetic", "handover", "--seed", "5"], name)
    kit = prepare_robot(trained_model, RobotConfig(), np.random.default_rng(0))
    start = trained_model.leader_handover.onset_reference
    follower = EmbodiedFollower(trained_model, kit, float(start[2]), start,
                                outcome_config=OutcomeConfig(give_back_after_s=LIVE_GIVE_BACK_S))
    follower.begin_trial("handover", keep_path=False)
    scene, controller = follower.scene, follower.controller
    rest = controller.rest_position
    both = lambda: scene.robot_grip is not None and scene.person_grip is not None  # noqa: E731
    session = LiveSession(follower)
    try:
        receiver = WristReceiver(name, session.on_sample, session.fault,
                                 resolve_timeout_s=60.0).start()
        try:
            ended = session.run(40.0, both)  # ends on the joint hold (as above)
        finally:
            receiver.stop()
        held_by_both = both()
        out = float(np.linalg.norm(scene.robot.hand_position() - rest))
        parked = session.park()
        report = _session_report(session, receiver, ended, parked, name, 60.0, None)
        hand = scene.robot.hand_position()
        robot_grip, person_grip = scene.robot_grip, scene.person_grip
    finally:
        stop_child(child)
        follower.close()
        kit.close()
    assert ended == "stopped" and held_by_both and out > 0.05
    assert report["parked"] is True
    # The transfer is over, not frozen halfway: the person no longer holds the object.
    assert person_grip is None or robot_grip is None
    if robot_grip is None:
        assert np.linalg.norm(hand - rest) < PARKED_M
    else:
        assert controller.carry_over and np.linalg.norm(hand - controller.target) < PARKED_M


def test_a_recording_with_duplicates_and_a_clock_gone_back_replays(small_model, tmp_path):
    """A live sender that sent a sample twice, or whose clock went back within the 200 ms
    the receiver accepts, left a recording with those times in it, and the replay the session
    prints to run refused it (``duplicate timestamp``, ``decreasing timestamp``). The
    recording now leaves out every sample not after the last one written, and counts them."""
    from sim.data.recordings import read_trial
    from sim.live.runner import LiveSession
    from sim.replay.session import IdealFollower

    record = tmp_path / "live.csv"
    session = LiveSession(IdealFollower(small_model, small_model.cds.slave.attractor),
                          record=record)
    wrist = np.asarray(small_model.handover_point)
    t0 = session.t0
    # 10 samples, the 5th twice, then the clock 0.1 s back, then on past where it was.
    stamps = [k / 100 for k in range(5)] + [0.04] + [k / 100 for k in range(5, 10)]
    stamps += [0.0, 0.05, 0.12, 0.13]
    for t in stamps:
        session.on_sample(t0 + t, wrist)
    session.close()
    trial = read_trial(record, "live", "handover", "live")
    assert np.all(np.diff(trial.t) > 0.0)
    np.testing.assert_allclose(trial.t, [k / 100 for k in range(10)] + [0.12, 0.13])
    assert session.report(_Received())["samples"]["not_recorded"] == 3


def test_a_killed_consumer_loses_at_most_the_last_100_ms_of_its_recording(small_model,
                                                                          tmp_path):
    from intent.bundle import save_handover_model
    from sim.data.recordings import read_trial
    from sim.live.lsl import child_environment

    name = stream_name("record")
    model = save_handover_model(tmp_path / "m.npz", small_model)
    record = tmp_path / "live.csv"
    stamps = []
    consumer = subprocess.Popen([sys.executable, "-m", "sim.cli", "live", str(model),
                                 "--stream", name, "--record", str(record)],
                                env=child_environment(), stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
    stream = synthetic_stream("handover", 2)
    publisher = _publish_in_thread(stream, name, wait_s=20.0,
                                   on_sample=lambda k, t: stamps.append(t))
    try:
        while len(stamps) < 240:  # 2 s of samples
            time.sleep(0.01)
        consumer.kill()
        killed_at = pylsl.local_clock()
    finally:
        consumer.wait()
    publisher.join(timeout=10)
    lines = record.read_text().splitlines()
    complete = [line for line in lines if line.count(",") == 3]
    assert lines[0] == "t,leader_x,leader_y,leader_z"
    recorded_span = float(complete[-1].split(",")[0]) - float(complete[1].split(",")[0])
    sent_before_kill = [t for t in stamps if t <= killed_at]
    # At most the last 100 ms lost (plus the transport's few milliseconds).
    assert (killed_at - stamps[0]) - recorded_span < 0.1 + 0.03
    assert len(complete) - 1 >= len(sent_before_kill) - 16
    tidy = tmp_path / "tidy.csv"
    tidy.write_text("\n".join(complete) + "\n")
    trial = read_trial(tidy, "live", "handover", "live")
    assert trial.n_steps == len(complete) - 1


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, exited and not yet reaped, does not)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGKILL])
def test_a_live_session_stopped_or_killed_stops_its_human_child(small_model, tmp_path, how):
    """``kill`` (SIGTERM: a supervisor's stop, ``timeout``) of ``live --human ... --loop``
    ended the session with no report and left its publisher child publishing forever; so did
    SIGKILL. Now SIGTERM stops the session as Ctrl-C does (its report, its JSON, the child
    stopped), and a child whose session is gone, however it went, stops itself."""
    from intent.bundle import save_handover_model
    from sim.live.lsl import child_environment

    model = save_handover_model(tmp_path / "m.npz", small_model)
    record, report = tmp_path / "live.csv", tmp_path / "live.json"
    session = subprocess.Popen([sys.executable, "-m", "sim.cli", "live", str(model),
                                "--record", str(record), "--json", str(report), "--human",
                                "--synthetic", "session", "--seed", "1", "--loop"],
                               env=child_environment(), stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    children = f"/proc/{session.pid}/task/{session.pid}/children"
    try:
        assert wait_until(lambda: record.exists() and len(record.read_text().splitlines())
                           > 20, 60.0), "the session never received samples"
        with open(children) as listed:
            child = int(listed.read().split()[0])
        session.send_signal(how)
        session.wait(timeout=20.0)
    finally:
        session.kill()
        session.wait()
    try:
        assert wait_until(lambda: not _alive(child), 10.0), "the publisher child publishes on"
    finally:
        if _alive(child):
            os.kill(child, signal.SIGKILL)
    if how == signal.SIGTERM:
        assert session.returncode == 0
        figures = json.loads(report.read_text())
        assert figures["samples"]["received"] > 20 and figures["ended"] == "interrupted"


def test_the_recording_replays_to_the_decisions_of_the_live_run(trained_model, tmp_path):
    from intent.pipeline import run_trial
    from sim.data.recordings import read_trial
    from sim.live.consumer import WristReceiver
    from sim.live.runner import LiveSession
    from sim.replay.session import IdealFollower

    name = stream_name("same")
    stream = synthetic_stream("session", 4)
    follower = IdealFollower(trained_model, trained_model.cds.slave.attractor)
    session = LiveSession(follower, record=tmp_path / "rec.csv")
    phases = []

    def on_sample(t, position):
        session.on_sample(t, position)
        phases.append(follower.record.gate_phase)

    publisher = _publish_in_thread(stream, name, wait_s=10.0)
    receiver = WristReceiver(name, on_sample, session.fault)
    receiver.start()
    try:
        session.run(stream.t[-1] + 2.5)
    finally:
        publisher.join()
        receiver.stop()
        session.close()
    trial = read_trial(tmp_path / "rec.csv", "rec", "handover", "live")
    replayed = run_trial(trained_model, trial.t, trial.leader).column("gate_phase")
    assert list(replayed) == phases
    assert {"place", "handover"} <= set(phases)


def test_the_stall_watch_runs_beside_a_session_and_matches_ticks_to_its_stalls():
    from sim.bench.stalls import StallWatch, on_a_stall

    watch = StallWatch()
    time.sleep(0.5)
    stalls = watch.stop()
    assert watch.cpus == sorted(os.sched_getaffinity(0))
    assert isinstance(stalls, list)
    assert all(cpu in watch.cpus and late > 0.004 for cpu, _, late in stalls)
    # A stall of core 1 from 10.000 s to 10.009 s: a tick due at 10.005 s (it started late at
    # 10.009 s) fell on it (on core 1, or on an unknown core), not on core 0; one a tick later
    # did not.
    stall = [(1, 10.000, 0.009)]
    assert on_a_stall(10.005, 10.012, stall, cpu=1)
    assert on_a_stall(10.005, 10.012, stall)
    assert not on_a_stall(10.005, 10.012, stall, cpu=0)
    assert not on_a_stall(10.015, 10.018, stall, cpu=1)


def test_a_pinned_session_runs_on_its_core_and_is_moved_back():
    from sim.live.runner import pinned_to

    cores = os.sched_getaffinity(0)
    with pinned_to(max(cores)) as cpu:
        assert os.sched_getaffinity(0) == {cpu}
    assert os.sched_getaffinity(0) == cores
    with pytest.raises(ValueError, match="not one this process may run on"):
        with pinned_to(max(cores) + 1000):
            pass


def test_a_live_command_goes_first_and_the_physics_it_has_no_time_for_waits(trained_model):
    from sim.robot.config import RobotConfig
    from sim.robot.embodiment import EmbodiedFollower, prepare_robot

    kit = prepare_robot(trained_model, RobotConfig(), np.random.default_rng(0))
    start = trained_model.leader_handover.onset_reference
    follower = EmbodiedFollower(trained_model, kit, float(start[2]), start)
    dt = 1.0 / RobotConfig().physics_hz
    try:
        follower.start_clock(0.0)
        steps_at_command = []
        follower.on_command(lambda: steps_at_command.append(follower.physics_steps))
        # No time left: the command goes out, no physics, the world lags the whole tick.
        follower.live_command(start)
        lag = follower.catch_up(0.05, lambda: True)
        assert steps_at_command == [0] and follower.physics_steps == 0
        assert lag == pytest.approx(0.05)
        # Time for three steps.
        budget = iter([False, False, False, True])
        follower.live_command(start)
        lag = follower.catch_up(0.06, lambda: next(budget))
        assert steps_at_command == [0, 0] and follower.physics_steps == 3
        assert lag == pytest.approx(0.06 - 3 * dt)
        # Time enough: the world catches up to within a step, after the command.
        follower.live_command(start)
        lag = follower.catch_up(0.07)
        assert steps_at_command == [0, 0, 3] and 0.0 <= lag < dt
        assert follower.physics_steps == int(0.07 / dt + 1e-9)
    finally:
        follower.close()
        kit.close()


def test_deadlines_that_pass_while_a_tick_overruns_are_counted_as_misses(small_model):
    from sim.live.runner import LiveSession
    from sim.replay.session import IdealFollower

    class SlowOnce(IdealFollower):
        """The 20th tick's world takes 35 ms: the deadlines 10 and 20 ms after its own pass
        with no tick; the one 30 ms after it gets its tick at once, 5 ms late, in time."""

        calls = 0

        def catch_up(self, t, out_of_time=None):
            SlowOnce.calls += 1
            if SlowOnce.calls == 20:
                time.sleep(0.035)
            return super().catch_up(t, out_of_time)

    session = LiveSession(SlowOnce(small_model, small_model.cds.slave.attractor))
    session.on_sample(pylsl.local_clock(), np.zeros(3))
    # Ten ticks past the slow one, however long setting up took (a loaded machine can spend
    # most of a fixed duration before the first tick, leaving the slow tick the last).
    session.run(duration_s=10.0, should_stop=lambda: SlowOnce.calls >= 30)
    report = session.report(_Received())
    slow = [tick for tick in report["missed_ticks"] if tick["work_ms"] > 30.0]
    assert len(slow) == 1 and slow[0]["skipped_after"] >= 2
    skipped = report["skipped_deadlines"]
    assert skipped >= 2 and report["deadline_misses"] >= skipped
    # The tick after the skipped ones ran at once, for a deadline that had passed when the
    # slow one ended, not at the next deadline ahead. (Its lateness alone says so only when
    # the slow tick started on time: one that started 6 ms late ends just after a deadline,
    # and the tick for it is under 2 ms late.)
    figures = session.figures
    slow_tick = int(np.flatnonzero(np.asarray(figures.tick_work) > 0.03)[0])
    slow_end = figures.tick_starts[slow_tick] + figures.tick_work[slow_tick]
    after = slow_tick + 1
    assert figures.tick_starts[after] - slow_end < 0.005
    assert figures.tick_starts[after] - figures.tick_lateness[after] <= slow_end + 5e-4


def test_a_session_no_sample_reached_has_no_outcome(small_model, capsys):
    """``bench live --seconds 0.5`` (over before the publisher's first sample) reported
    0 samples and the outcome ``stayed``, as if a placement had been stayed through."""
    from sim.commands.live import print_report
    from sim.live.runner import LiveSession
    from sim.replay.session import IdealFollower
    from sim.robot.config import OutcomeConfig
    from sim.robot.outcome import TrialMonitor

    class Judged(IdealFollower):
        """An ideal hand with a trial monitor, as the simulated iCub has."""

        monitor = TrialMonitor("handover", np.zeros(3), OutcomeConfig())

        def end_trial(self):
            return self.monitor

    silent = LiveSession(Judged(small_model, small_model.cds.slave.attractor))
    report = silent.report(_Received())
    assert report["outcome"] is None
    print_report(report)
    assert "no sample reached the pipeline" in capsys.readouterr().out
    still = LiveSession(Judged(small_model, small_model.cds.slave.attractor))
    still.on_sample(pylsl.local_clock(), np.asarray(small_model.handover_point))
    assert still.report(_Received())["outcome"] == "stayed"


class _Received:
    """What :meth:`LiveSession.report` reads of a receiver."""

    received = lost = backward = dropped = 0
    rate_hz = 100.0
    measured_rate_hz = None

    class layout:
        unit = "meters"
        labels = ["x", "y", "z"]
        indices = [0, 1, 2]


def test_a_session_ended_just_after_a_handover_decision_is_unfinished_not_timed_out():
    """A session stopped (Ctrl-C, SIGTERM, ``--duration``) while the robot reached for the
    object was reported ``timeout``, as if the robot had failed to take it in time, a moment
    after the decision. It is now ``unfinished``; a handover not taken within its movement
    (the gate idle again), or within ``UNFINISHED_S`` of its decision (a robot that cannot
    reach, stopped after 30 s), is still ``timeout``, and a failure still comes first."""
    from sim.live.runner import UNFINISHED_S, _session_outcome
    from sim.robot.config import OutcomeConfig

    class Monitor:
        contact_t = drop_t = math.nan
        config = OutcomeConfig()

    def movement(end, taken, decision="handover", handover_t=10.0):
        return {"start": 0.0, "end": end, "decision": decision, "taken": taken,
                "handover_t": handover_t if decision == "handover" else None,
                "max_hand_from_rest_m": 0.0}

    taken, missed = movement(2.0, True, handover_t=1.0), movement(5.0, False, handover_t=4.0)
    under_way = movement(None, False)
    soon, late = 10.0 + 0.9 * UNFINISHED_S, 10.0 + 1.1 * UNFINISHED_S
    assert _session_outcome(Monitor(), [taken, under_way], soon) == "unfinished"
    assert _session_outcome(Monitor(), [taken, under_way], late) == "timeout"
    assert _session_outcome(Monitor(), [missed, under_way], soon) == "timeout"
    assert _session_outcome(Monitor(), [taken, movement(None, True)], late) == "success"
    assert _session_outcome(Monitor(), [movement(None, False, "place")], soon) == "stayed"
    contact = Monitor()
    contact.contact_t = 1.0
    assert _session_outcome(contact, [under_way], soon) == "contact"


def test_metres_declared_as_millimetres_are_reported_and_an_all_zero_wrist_is_missing():
    """A sender of metres whose channels declare millimetres read as a hand standing still
    within a millimetre of the capture origin: the robot rightly stayed, and nothing said
    why. After a second of it the session now hears ``unit suspect``, once. A wrist of exactly
    (0, 0, 0), an occluded marker as capture SDKs give it, was read as a position at the
    origin; it is now missing."""
    from sim.live.consumer import UNIT_CHECK_S

    name = stream_name("metres-as-mm")
    outlet = pylsl.StreamOutlet(wrist_stream_info(name, 100.0, name, unit="millimeters"))
    received, faults = [], []
    with _receiving(outlet, name, lambda t, p: received.append(p),
                    lambda kind, detail: faults.append((kind, detail))):
        n = int(1.3 * UNIT_CHECK_S * 100)
        for _ in on_deadlines(100.0, n):  # at the rate declared
            outlet.push_sample([0.1, -0.3, 0.8])
        outlet.push_sample([0.0, 0.0, 0.0])
        assert wait_until(lambda: len(received) == n + 1, 5.0), f"{len(received)} of {n + 1}"
    np.testing.assert_allclose(received[0], [1e-4, -3e-4, 8e-4], atol=1e-9)
    assert received[-1] is None
    assert [kind for kind, _ in faults] == ["unit suspect"], faults
    assert "does the sender send metres as millimeters?" in faults[0][1]


@pytest.mark.parametrize("unit, scale, wrist, suspect", [
    ("millimeters", 0.001, [100.0, -300.0, 800.0], False),  # a wrist in millimetres
    ("millimeters", 0.001, [0.1, -0.3, 0.8], True),  # metres declared as millimetres
    ("centimeters", 0.01, [30.0, 50.0, 110.0], False),  # a wrist in centimetres
    ("centimeters", 0.01, [0.3, 0.5, 1.1], True),  # metres, 1.2 m from a floor origin
    ("meters", 1.0, [0.001, 0.0, 0.0], False),  # metres are not checked
])
def test_the_unit_check_reports_only_a_wrist_that_stays_near_the_origin(unit, scale, wrist,
                                                                        suspect):
    """The check on the sample's own numbers, over 1.3 s at 100 Hz: a sender of metres that
    declares centimetres, its wrist 1.2 m from a capture origin on the floor, was missed
    when the check read the scaled position (1.2 cm, beyond 1 cm); a genuine wrist in
    millimetres or centimetres is never reported, however long it stays."""
    from types import SimpleNamespace

    from sim.live.consumer import WristReceiver

    faults = []
    receiver = SimpleNamespace(layout=SimpleNamespace(unit=unit, scale=scale),
                               _unit_checked=False, _near_origin_since=None,
                               on_fault=lambda kind, detail: faults.append(kind))
    for k in range(130):
        WristReceiver._check_unit(receiver, 0.01 * k, np.asarray(wrist))
    assert faults == (["unit suspect"] if suspect else [])


def test_the_replay_line_of_a_recording_replays_it_as_the_session_ran(tmp_path):
    """``live --sim --frame CALIB.json --record R.csv`` printed ``replay it with: resonance
    replay M R.csv --label handover``: pasted, that replayed the pipeline alone with an
    ideal hand, not the simulated iCub standing where the calibration put it."""
    from argparse import Namespace

    from sim.commands.live import _replay_line

    model, record, frame = tmp_path / "m.npz", tmp_path / "my run.csv", tmp_path / "c.json"
    root2task = object()  # a calibration's root2task, read from the file
    base = f"resonance replay {model} '{record}' --label handover"

    def line(sim, frame, root2task):
        return _replay_line(Namespace(model=model, record=record, sim=sim, frame=frame),
                            root2task)

    assert line(False, None, None) == base
    assert line(False, frame, root2task) == base
    assert line(True, frame, root2task) == f"{base} --sim --frame {frame}"
    # A calibration of capture2task alone (the recording is in the task frame already) is
    # not one replay --frame reads: it would refuse the file for want of root2task.
    assert line(True, frame, None) == f"{base} --sim"


def test_a_session_gives_the_interpreter_settings_it_changed_back(small_model):
    """The loop freezes the garbage collector's objects and shortens the switch interval for
    its ticks, and the arm's parking after it; both are the process's, so a notebook or a
    test process that runs a session gets them back as they were when it closes the session,
    however the loop ended."""
    import gc

    from sim.live.runner import LiveSession
    from sim.replay.session import IdealFollower

    before = sys.getswitchinterval()
    frozen = gc.get_freeze_count()
    for ending in ("stopped", "raised"):
        session = LiveSession(IdealFollower(small_model, small_model.cds.slave.attractor))
        session.on_sample(pylsl.local_clock(), np.zeros(3))
        ticks = []

        def should_stop(ticks=ticks, ending=ending):
            ticks.append(1)
            if ending == "raised" and len(ticks) == 3:
                raise KeyboardInterrupt
            return len(ticks) >= 3

        try:
            if ending == "raised":
                with pytest.raises(KeyboardInterrupt):
                    session.run(duration_s=10.0, should_stop=should_stop)
            else:
                assert session.run(duration_s=10.0, should_stop=should_stop) == "stopped"
            # Parking the arm runs on the session's settings.
            assert sys.getswitchinterval() == 0.001
        finally:
            session.close()
        assert sys.getswitchinterval() == before
        assert gc.get_freeze_count() == frozen
