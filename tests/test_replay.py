"""sim.replay.session and resonance replay: deterministic replays through the simulated iCub,
the back-to-back session, the stream's construction, the trace read back, the command line."""

import json
import math
import sys
from collections import Counter

import numpy as np
import pytest
from _support import TEST_SUBJECTS

from intent.bundle import save_handover_model
from sim.cli import main
from sim.data.recordings import read_dataset, split_by_subject, write_dataset
from sim.replay.session import build_stream, placement_wrist, replay_trials, summarise_replays
from sim.robot.config import OutcomeConfig, RobotConfig, SceneConfig
from sim.robot.embodiment import prepare_robot
from sim.trace import paths


@pytest.fixture(scope="module")
def held_out(dataset):
    _, test = split_by_subject(dataset, TEST_SUBJECTS)
    return test


@pytest.fixture(scope="module")
def kit(trained_model):
    with prepare_robot(trained_model, RobotConfig(), np.random.default_rng(0)) as shared:
        yield shared


def test_the_stream_holds_still_after_each_trial_and_moves_between_them(small_model,
                                                                         held_out):
    place, handover = held_out.with_label("place")[0], held_out.with_label("handover")[0]
    scene = SceneConfig()
    stream = build_stream(small_model, [place, handover], scene)
    assert np.all(np.diff(stream.t) > 0)
    (_, first, last, offset), (_, second, end, offset2) = stream.segments
    np.testing.assert_allclose(stream.t[first:first + place.n_steps] - offset, place.t)
    settle = stream.t[last - 1] - (place.t[-1] + offset)
    assert settle == pytest.approx(scene.settle_s, abs=0.01)
    # Between the trials the hand moves from where the first ended to where the second starts.
    np.testing.assert_allclose(stream.wrist[second - 1], stream.wrist[second], atol=1e-9)
    assert stream.t[second] - stream.t[last - 1] == pytest.approx(scene.rest_gap_s, abs=0.02)
    assert end == stream.t.size


def test_the_pipeline_sees_the_rest_between_trials(small_model, held_out):
    """The rest between trials was built into the stream but never played: the pipeline met
    a 2 s gap in its samples and the person's hand jumped to the next trial's start in one
    control tick. Every sample of the stream now reaches the pipeline, in order."""
    trials = [held_out.with_label("place")[0], held_out.with_label("handover")[0]]
    stream = build_stream(small_model, trials, SceneConfig())

    class Steps:
        times = []

        def step(self, record):
            self.times.append(record.t)

    replay_trials(small_model, trials, tracer=Steps(), sim=False)
    np.testing.assert_array_equal(Steps.times, stream.t)


def test_a_replay_is_deterministic_and_takes_the_object(trained_model, held_out, kit):
    handover = held_out.with_label("handover")[0]
    first = replay_trials(trained_model, [handover], kit=kit)
    second = replay_trials(trained_model, [handover], kit=kit)
    assert json.dumps(first, sort_keys=True) == json.dumps(second, sort_keys=True)
    assert first["decision"] == "handover" and first["outcome"] == "success"
    assert first["onset_to_transfer_s"] > 0 and first["closest_hands_m"] > 0
    assert 0.3 < first["path_scale"] < 1.0 and first["mapped_path_rmse_m"] < 0.08


def test_the_papers_session_stays_still_then_takes_the_object(trained_model, held_out, kit):
    place, handover = held_out.with_label("place")[0], held_out.with_label("handover")[0]
    result = replay_trials(trained_model, [place, handover], kit=kit)
    assert [s["outcome"] for s in result["segments"]] == ["stayed", "success"]
    assert result["segments"][0]["max_hand_from_rest_m"] < 0.05
    assert "outcome" not in result  # several trials: per segment only


def test_after_a_handover_the_robot_does_not_reach_again_in_that_movement(trained_model,
                                                                          held_out, kit):
    """Trials replayed back to back: at the next trial the object goes back to the person's
    hand while the gate may still be engaged on the handover before. The robot once coupled
    again there, reaching 0.4 m out during the placement that followed (``reached``), or
    touching the person's hand at the next handover (``contact``); it now takes once per
    movement, and its way back to rest is not counted as a reach."""
    dyad = [t for t in held_out.trials if t.subject == "dyad07"]
    handovers = [t for t in dyad if t.label == "handover"]
    place = next(t for t in dyad if t.label == "place")
    result = replay_trials(trained_model, [handovers[0], place, handovers[1], handovers[2]],
                           kit=kit)
    segments = result["segments"]
    assert [s["outcome"] for s in segments] == ["success", "stayed", "success", "success"]
    assert segments[1]["max_hand_from_rest_m"] > 0.1  # it began the placement away from rest
    assert segments[1]["max_reach_m"] < 0.05


def test_held_out_placements_stay_and_handovers_succeed(trained_model, held_out, kit):
    # Two of each of dyad08 (the whole held-out table: resonance replay M datasets/hhi).
    trials = [t for t in held_out.trials if t.subject == "dyad08"]
    trials = [t for t in trials if t.label == "place"][:2] + [
        t for t in trials if t.label == "handover"][:2]
    records = [replay_trials(trained_model, [t], kit=kit) for t in trials]
    outcomes = Counter((r["label"], r["outcome"]) for r in records)
    assert outcomes == Counter({("place", "stayed"): 2, ("handover", "success"): 2})
    summary = summarise_replays(records)
    assert summary["placements_stayed_rate"] == 1.0 and summary["success_rate"] == 1.0
    assert summary["by_subject"]["dyad08"]["contact_rate"] == 0.0


def test_a_placement_that_touched_the_person_is_counted_though_it_is_reached():
    # A placement's outcome is stayed or reached; a touch there must not vanish from the table.
    def record(subject, label, outcome, contact_time=None):
        return {"subject": subject, "label": label, "outcome": outcome,
                "onset_to_transfer_s": 1.0 if outcome == "success" else None,
                "contact_time": contact_time, "arrival_time_difference_s": 0.0,
                "peak_speed_time_difference_s": 0.0, "mapped_path_rmse_m": 0.02,
                "path_scale": 0.6}

    summary = summarise_replays([record("a", "handover", "success"),
                                 record("a", "place", "reached", contact_time=0.7),
                                 record("b", "handover", "contact", contact_time=0.4),
                                 record("b", "place", "stayed")])
    assert summary["touched_person"] == 2 and summary["contact_rate"] == 0.5
    assert summary["by_subject"]["a"]["touched_person"] == 1
    assert summary["by_subject"]["a"]["contact_rate"] == 0.0


def test_without_the_robot_the_pipeline_drives_an_ideal_hand(trained_model, held_out):
    handover = held_out.with_label("handover")[0]
    result = replay_trials(trained_model, [handover], sim=False)
    assert result["decision"] == "handover" and result["outcome"] is None
    assert result["steps"] == 0 and not result["sim"]


def test_a_trace_reads_back_with_every_entity(trained_model, held_out, kit, tmp_path):
    """Every entity of docs/simulation.md's table, at the rate of what it observes. The iCub's
    meshes were logged under ``visual_<geometry type>``, so of a link with two (an upper arm
    and its elbow) one replaced the other; every chunk also carried Rerun's ``log_time``, a
    third timeline beside the two the docs name."""
    import rerun.chunk

    from sim.robot.config import RIGHT_ARM_JOINTS
    from sim.trace.tracer import Tracer

    handover = held_out.with_label("handover")[0]
    with Tracer(tmp_path / "replay.rrd") as tracer:
        result = replay_trials(trained_model, [handover], kit=kit, tracer=tracer)
    rows, timelines = Counter(), set()
    for chunk in rerun.chunk.RrdReader(tmp_path / "replay.rrd").stream():
        rows[str(chunk.entity_path).lstrip("/")] += chunk.num_rows
        timelines.add(tuple(sorted(chunk.timeline_names)))
    assert timelines == {(), (paths.SESSION_TIME, paths.TRIAL_TIME)}
    ticks = round((handover.t[-1] - handover.t[0] + SceneConfig().settle_s) * 100)
    samples = handover.n_steps + round(SceneConfig().settle_s * 120)
    measured = samples - int(np.count_nonzero(~np.all(np.isfinite(handover.leader), axis=1)))
    per_sample = (paths.EVIDENCE, paths.PARTNER_SHIFT, paths.GATE, paths.DECISION,
                  paths.DESIRED, paths.PERSON_FILTERED, paths.psi_series("progress"),
                  paths.psi_series("speed"), *(f"{paths.COMMAND}/{axis}" for axis in "xyz"))
    for entity in per_sample:
        assert abs(rows[entity] - samples) <= 2, entity
    assert abs(rows[paths.PERSON_RAW] - measured) <= 2
    per_tick = (paths.OBJECT, paths.HAND_TARGET, paths.HAND_POINT, paths.PERSON_HAND,
                paths.robot_link("r_hand"), paths.robot_link("r_shoulder_3"),
                *(paths.joint_series(joint) for joint in RIGHT_ARM_JOINTS))
    for entity in per_tick:
        assert abs(rows[entity] - ticks) <= 2, entity
    assert rows[paths.UPPER] == rows[paths.LOWER] == 2
    assert rows[paths.TABLE] == rows[paths.TOWER] == rows[paths.FLOOR] == rows[paths.WORLD] == 1
    assert rows[paths.EVENTS] >= 5  # trial, gate changes, decisions, grasp, transfer
    # The right upper arm's two meshes, each its own (static) entity.
    for index in (0, 1):
        assert rows[paths.robot_visual("r_shoulder_3", index)] == 2  # transform, mesh
    assert rows[paths.robot_visual("chest", 0)] == 2
    assert result["outcome"] == "success"


def test_the_filters_rejections_and_every_step_signal_reach_the_trace(trained_model, dataset,
                                                                     tmp_path):
    """Of the filter's events only a restart was traced: a rejected sample was drawn as an
    accepted one, and a re-initialisation made the filtered wrist jump 13 cm with nothing in
    the event log (dyad08_t03: 7 samples rejected, then re-initialised). Neither was the
    sample's own evidence, the unbounded total, the filter's speed and innovation, the
    forced decision, the engagement or the reach phase."""
    import rerun.chunk

    from sim.trace.tracer import Tracer

    class Steps:
        records = []

        def step(self, record):
            self.records.append(record)

    trial = next(t for t in dataset.trials if t.trial_id == "dyad08_t03")
    with Tracer(tmp_path / "t.rrd") as tracer:
        replay_trials(trained_model, [trial], tracer=(tracer, Steps()), sim=False)
    records = Steps.records
    events = Counter(r.kalman_event for r in records)
    assert events["outlier"] >= 5 and events["reinit"] >= 1  # the case the test is about
    texts, rows, colours = [], Counter(), []
    for chunk in rerun.chunk.RrdReader(tmp_path / "t.rrd").stream():
        entity, batch = str(chunk.entity_path).lstrip("/"), chunk.to_record_batch()
        rows[entity] += chunk.num_rows
        if entity == paths.EVENTS:
            column = next(c for c in batch.schema.names if c.endswith("Text") or ":text" in c)
            texts += [v[0] for v in batch.column(column).to_pylist()]
        if entity == paths.PERSON_RAW:
            column = next(c for c in batch.schema.names if "color" in c.lower())
            colours += [v[0] for v in batch.column(column).to_pylist()]
    assert sum(text.startswith("filter: sample rejected") for text in texts) == \
        events["outlier"]
    assert sum(text.startswith("filter: re-initialised") for text in texts) == events["reinit"]
    assert len(set(colours)) == 2  # the rejected samples drawn apart from the accepted
    assert Counter(colours).most_common()[-1][1] == events["outlier"]
    for entity in (paths.EVIDENCE_TOTAL, paths.FORCED, paths.ENGAGED):
        assert rows[entity] == len(records), entity
    for entity, field in ((paths.INCREMENT, "llr_increment"),
                          (paths.LOG_LIK_HANDOVER, "log_lik_handover"),
                          (paths.LOG_LIK_PLACE, "log_lik_place"),
                          (paths.REACH_PHASE, "reach_phase"),
                          (paths.MAHALANOBIS2, "mahalanobis2")):
        finite = sum(math.isfinite(getattr(r, field)) for r in records)
        assert 0 < rows[entity] == finite, entity
    assert rows[paths.FILTER_SPEED] == sum(np.all(np.isfinite(r.velocity)) for r in records)


def test_replay_command_json_and_its_errors(trained_model, held_out, tmp_path, capsys,
                                            monkeypatch):
    model = save_handover_model(tmp_path / "m.npz", trained_model)
    data = write_dataset(tmp_path / "data", held_out.trials[:2], held_out.metadata)
    trials = sorted((data / "trials").glob("*.csv"))
    out = tmp_path / "r.json"
    assert main(["replay", str(model), *map(str, trials), "--sim", "--json", str(out)]) == 0
    capsys.readouterr()
    result = json.loads(out.read_text())
    assert [s["trial_id"] for s in result["segments"]] == [t.stem for t in trials]
    assert {"decision", "outcome", "closest_hands_m", "onset_to_transfer_s",
            "arrival_time_difference_s", "mapped_path_rmse_m"} <= set(result["segments"][0])
    loose = tmp_path / "loose.csv"
    loose.write_bytes(trials[0].read_bytes())
    assert main(["replay", str(model), str(loose)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not in a dataset's manifest" in err[0] and "--label" in err[0]
    # A --label against the manifest's was ignored without a word.
    wrong = "place" if result["segments"][0]["label"] == "handover" else "handover"
    assert main(["replay", str(model), str(trials[0]), "--label", wrong]) == 2
    assert f"field 'label': its dataset's manifest labels it {result['segments'][0]['label']}" \
        in capsys.readouterr().err
    # A missing file was "not in a dataset's manifest: say its action with --label".
    assert main(["replay", str(model), str(tmp_path / "typo.csv")]) == 2
    assert f"{tmp_path / 'typo.csv'}: no such trial file or dataset folder" in (
        capsys.readouterr().err)
    # A lab's file names: once refused as an invalid trial id, without naming the file.
    named = tmp_path / "Übergabe (1).csv"
    named.write_bytes(trials[0].read_bytes())
    assert main(["replay", str(model), str(named), "--label", "place", "--json", str(out)]) == 0
    capsys.readouterr()
    assert json.loads(out.read_text())["segments"][0]["trial_id"] == "bergabe_1"
    # One file replayed twice, and another whose name makes the same id: once three records
    # of one id, which no reader of the JSON could tell apart.
    twin = tmp_path / "bergabe 1.csv"
    twin.write_bytes(trials[0].read_bytes())
    assert main(["replay", str(model), str(named), str(named), str(twin), "--label", "place",
                 "--json", str(out)]) == 0
    capsys.readouterr()
    assert [s["trial_id"] for s in json.loads(out.read_text())["segments"]] == [
        "bergabe_1", "bergabe_1_2", "bergabe_1_3"]
    assert main(["replay", str(model), str(data), "--trace", str(tmp_path / "x.rrd")]) == 2
    assert "--trace writes one session" in capsys.readouterr().err
    # A dataset's trials are replayed in workers as fast as they go: neither shown nor paced.
    # (A display that answers, so that the refusal is the dataset's, not the display's.)
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setattr("sim.commands.arguments._x_server_answers", lambda display: True)
    for flag, says in (("--gui", "--gui shows one session"),
                       ("--realtime", "--realtime paces one session")):
        assert main(["replay", str(model), str(data), "--sim", flag]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and says in err[0] and "not a dataset" in err[0]
    # Options of the other mode were silently ignored: a dataset's action is its manifest's,
    # and trial files are one session, neither selected by subject nor spread over workers.
    assert main(["replay", str(model), str(data), "--label", "place"]) == 2
    assert "--label names the action of one session" in capsys.readouterr().err
    for flag in (["--subjects", "nobody"], ["--workers", "2"]):
        assert main(["replay", str(model), str(trials[0]), *flag]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"{flag[0]} applies to a dataset folder" in err[0]
    # A one-row trial was replayed as "undecided" (exit 0), while evaluate refused it.
    single = tmp_path / "single.csv"
    single.write_text("\n".join(trials[0].read_text().splitlines()[:2]) + "\n")
    assert main(["replay", str(model), str(single), "--label", "place"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "single.csv, line 2, field 'leader_x': one leader sample" in err[0]


@pytest.mark.parametrize("command", [["replay", "MODEL", "TRIAL", "--sim", "--gui"],
                                     ["live", "MODEL", "--stream", "x", "--sim", "--gui"],
                                     ["live", "MODEL", "--gui", "--human", "--synthetic",
                                      "handover"]])
@pytest.mark.parametrize("display", [None, ""])
def test_gui_without_a_display_is_one_line_before_any_work(tmp_path, capsys, monkeypatch,
                                                          command, display):
    """On Linux PyBullet's GUI needs X: refused before the model is even read (the model file
    here does not exist), not with PyBullet's X11 errors and exit code 1."""
    from sim.commands.demo import SHIPPED_DATASET

    monkeypatch.setattr(sys, "platform", "linux")
    if display is None:
        monkeypatch.delenv("DISPLAY", raising=False)
    else:
        monkeypatch.setenv("DISPLAY", display)
    names = {"MODEL": str(tmp_path / "missing.npz"),
             "TRIAL": str(SHIPPED_DATASET / "trials" / "dyad07_t01.csv")}
    assert main([names.get(word, word) for word in command]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"resonance {command[0]}: error: --gui needs a display: DISPLAY is not set"]


def test_gui_with_a_display_or_off_linux_is_not_refused(monkeypatch, tmp_path):
    """A display whose X server accepts a connection passes (a listening socket stands in
    for the server); one where nothing listens (DISPLAY=:99 left over from an Xvfb that has
    exited, a forwarding that is gone) is refused with its name, before PyBullet's X11 errors."""
    import socket

    from dynamics.errors import DataError
    from sim.commands import arguments
    from sim.commands.arguments import check_gui

    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setattr(arguments, "X11_SOCKET_DIR", str(tmp_path))
    monkeypatch.delenv("DISPLAY", raising=False)
    check_gui(False)
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as server:
        server.bind(str(tmp_path / "X7"))
        server.listen()
        for display in (":7", ":7.0", "unix:7"):
            monkeypatch.setenv("DISPLAY", display)
            check_gui(True)
    for display in (":7", ":8.0", "127.0.0.1:53"):  # the socket closed; port 6053: no server
        monkeypatch.setenv("DISPLAY", display)
        with pytest.raises(DataError, match=f"no X server answers on DISPLAY={display}$"):
            check_gui(True)
    monkeypatch.setenv("DISPLAY", ":99")
    check_gui(False)
    monkeypatch.setattr(sys, "platform", "darwin")  # Cocoa, no X
    check_gui(True)


@pytest.mark.parametrize("flag, says", [(["--gui"], "--gui shows"),
                                        (["--frame", "calib.json"], "--frame places")])
def test_robot_options_without_sim_are_refused_before_any_work(tmp_path, capsys, flag, says):
    """``replay M trial.csv --gui`` (or ``--frame CALIB.json``) without ``--sim`` replayed
    the pipeline alone with an ideal hand, no window shown and the calibration never read,
    without a word; it is now one line before the model is read (here it does not exist)."""
    from sim.commands.demo import SHIPPED_DATASET

    trial = str(SHIPPED_DATASET / "trials" / "dyad07_t01.csv")
    assert main(["replay", str(tmp_path / "missing.npz"), trial, *flag]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"resonance replay: error: {says} the simulated iCub: add --sim"]


@pytest.mark.parametrize("workers", [2])
def test_replay_dataset_on_two_workers_matches_one_process(trained_model, held_out, tmp_path,
                                                           workers, kit, capsys):
    model = save_handover_model(tmp_path / "m.npz", trained_model)
    trials = [held_out.with_label("place")[1], held_out.with_label("handover")[1]]
    data = write_dataset(tmp_path / "data", trials, held_out.metadata)
    out = tmp_path / "d.json"
    assert main(["replay", str(model), str(data), "--sim", "--workers", str(workers),
                 "--json", str(out)]) == 0
    # Progress by trial as each is done (it was by partner: one line per 36 s or so).
    progress = [line for line in capsys.readouterr().err.splitlines() if line.startswith("[")]
    assert [line.split()[0] for line in progress] == ["[1/2]", "[2/2]"]
    assert {line.split()[2] for line in progress} == {t.trial_id for t in trials}
    result = json.loads(out.read_text())
    direct = [replay_trials(trained_model, [t], kit=kit) for t in read_dataset(data).trials]
    for record, alone in zip(result["trials"], direct, strict=True):
        assert record["outcome"] == alone["outcome"]
        assert record["decision_time"] == pytest.approx(alone["decision_time"])
    assert result["summary"]["trials"] == 2


def test_a_recording_with_one_leader_sample_still_replays_and_names_an_outcome(
        trained_model, held_out, kit):
    """Found by the robustness profile (a jump, then 30 Hz): the replay ran, then its record
    asked for the leader's onset, which one sample cannot give."""
    from sim.data.recordings import Trial
    from sim.robot.outcome import OUTCOMES

    trial = held_out.with_label("handover")[0]
    leader = np.full_like(trial.leader, np.nan)
    leader[0] = trial.leader[0]
    lone = Trial(trial.trial_id, trial.label, trial.subject, trial.t, leader, trial.follower)
    result = replay_trials(trained_model, [lone], kit=kit)
    assert result["outcome"] in OUTCOMES and result["onset_to_transfer_s"] is None
    assert result["arrival_time_difference_s"] is None


@pytest.mark.parametrize("kept", ["one sample", "first third", "last third"])
def test_a_follower_recorded_in_part_leaves_the_human_likeness_null(trained_model, held_out,
                                                                    kit, kept):
    """A handover whose recorded follower has a single sample ended the replay on an
    IndexError after the physics (its peak speed needs two); one recorded only in the first
    third of the trial (the marker lost before the leader moved) gave an arrival 1.5 s late
    against a track that had stopped, and NaN path figures, which ``--json`` wrote as the
    invalid JSON ``NaN``; one whose marker was found only in the last third compared the
    robot's path with a reach mapped from mid-reach (a path scale of 1.37 against 0.62).
    Without a recorded reach to compare with, the four figures are null and the outcome
    stands."""
    from sim.data.recordings import Trial

    trial = held_out.with_label("handover")[0]
    follower = np.full_like(trial.follower, np.nan)
    part = {"one sample": slice(5, 6), "first third": slice(0, trial.n_steps // 3),
            "last third": slice(2 * trial.n_steps // 3, None)}[kept]
    follower[part] = trial.follower[part]
    cut = Trial(trial.trial_id, trial.label, trial.subject, trial.t, trial.leader, follower)
    result = replay_trials(trained_model, [cut], kit=kit)
    json.dumps(result, allow_nan=False)
    assert result["outcome"] == "success"
    for key in ("arrival_time_difference_s", "peak_speed_time_difference_s",
                "mapped_path_rmse_m", "path_scale"):
        assert result[key] is None, key


def test_a_replay_stopped_by_sigterm_closes_its_trace(small_model, held_out, tmp_path):
    """SIGTERM (a supervisor's stop, ``timeout``) of ``replay ... --sim --trace T.rrd`` killed
    the process (exit 143) mid-write: the trace had no footer, and Rerun's store could not
    read it. SIGTERM now ends any command as Ctrl-C does: the trace is closed and reads back
    whole, with the one line and exit code 130 of an interrupt."""
    import signal
    import subprocess
    import time

    import rerun.chunk

    model = save_handover_model(tmp_path / "m.npz", small_model)
    files = [str(trial.source) for trial in held_out.trials[:4]]
    trace = tmp_path / "session.rrd"
    replay = subprocess.Popen([sys.executable, "-m", "sim.cli", "replay", str(model), *files,
                               "--sim", "--trace", str(trace)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120.0
        while not (trace.exists() and trace.stat().st_size > 1_000_000):
            assert replay.poll() is None and time.monotonic() < deadline, "no trace written"
            time.sleep(0.05)
        replay.send_signal(signal.SIGTERM)
        _, err = replay.communicate(timeout=60.0)
    finally:
        replay.kill()
        replay.wait()
    assert replay.returncode == 130 and err.strip() == "resonance replay: interrupted"
    store = rerun.chunk.RrdReader(trace).store()
    assert store is not None


def test_an_engaged_robot_holds_over_a_gap_with_no_samples(trained_model, held_out, kit):
    """The scene's replay ran its control ticks on the last command through a gap with no
    samples (a recording of a stream gone silent): the arm went on toward the person for the
    whole gap, where live holds after COMMAND_FRESH_S. An engaged arm now holds once its
    command is that old."""
    from intent.pipeline import COMMAND_FRESH_S
    from sim.robot.embodiment import EmbodiedFollower

    class Targets:
        def __init__(self):
            self.ticks = []

        def tick(self, t, follower):
            self.ticks.append((t, follower.controller.target.copy()))

    handover = held_out.with_label("handover")[0]
    targets = Targets()
    with EmbodiedFollower(trained_model, kit, float(np.nanmin(handover.leader[:, 2])),
                          handover.leader[0], tracer=targets) as follower:
        follower.start_clock(float(handover.t[0]))
        for t, wrist in zip(handover.t, handover.leader, strict=True):
            sample = wrist if np.all(np.isfinite(wrist)) else None
            follower.advance(float(t), follower._wrist if sample is None else wrist)
            record = follower.sample(float(t), sample)
            if record.engaged and np.linalg.norm(record.command) > 0.1:
                break
        else:
            raise AssertionError("the handover never engaged")
        last = float(record.t)
        follower.advance(last + 0.3, follower._wrist)
    during = [(t, target) for t, target in targets.ticks if t > last]
    moving = [t for (t, a), (_, b) in zip(during, during[1:], strict=False)
              if np.linalg.norm(b - a) > 1e-9]
    assert during and moving, "the arm did not follow the command at all"
    # Ticks at 100 Hz: the last that moves the arm is within one tick of the bound.
    assert max(moving) <= last + COMMAND_FRESH_S + 0.01 + 1e-9


def test_a_blocked_hands_back_offs_reach_the_trace(tmp_path):
    import types

    import rerun.chunk

    from sim.robot.config import RobotConfig
    from sim.trace.tracer import Tracer

    controller = types.SimpleNamespace(back_offs=0, given_up=False)
    with Tracer(tmp_path / "t.rrd") as tracer:
        # Backing off, holding on (no new event), given up, to rest, backing off again.
        for t, count in enumerate((0, 1, 1, 2, 2, 0, 1)):
            tracer._at(0.1 * t)
            controller.back_offs = count
            controller.given_up = count > RobotConfig().back_off_retries
            tracer._back_off_events(controller)
    rows = sum(chunk.num_rows for chunk in rerun.chunk.RrdReader(tmp_path / "t.rrd").stream()
               if str(chunk.entity_path).lstrip("/") == paths.EVENTS)
    assert rows == 3


def test_a_back_off_is_counted_in_the_trials_record(trained_model, held_out, kit):
    import types

    from sim.robot.embodiment import EmbodiedFollower

    handover = held_out.with_label("handover")[0]
    start = handover.leader[0]
    with EmbodiedFollower(trained_model, kit, float(np.nanmin(handover.leader[:, 2])),
                          start) as follower:
        follower.start_clock(0.0)
        monitor = follower.begin_trial("handover")
        follower.record = types.SimpleNamespace(gate_phase="handover", engaged=True,
                                                command=np.zeros(3), position=start, t=0.0)
        controller, couple = follower.controller, follower.controller.couple

        def blocked(*args):  # the hand found blocked in this tick
            controller._back_offs += 1
            return couple(*args)

        controller.couple = blocked
        follower.live_command(start)
        follower.live_command(start)
        controller.couple = couple
        follower.live_command(start)
        follower.end_trial()
    assert monitor.back_offs == 2


def test_every_path_of_the_arm_is_given_the_perceived_wrist(trained_model, held_out, kit):
    """Only the coupled reach was given the person's perceived wrist to keep the hand clear
    of: going back to rest and carrying the object went straight, through it if it was in
    the way. Each is now given the filtered wrist at the last accepted measurement, through
    a gap (an occluded hand is still there; not the filter's drifting prediction) and after
    it (where the person was last seen), and NaN (no keep-out, the arm goes on) before any
    sample. The movement over (the gate idle) ends a reach given up."""
    import types

    from sim.robot.embodiment import EmbodiedFollower

    handover = held_out.with_label("handover")[0]
    start = handover.leader[0]
    with EmbodiedFollower(trained_model, kit, float(np.nanmin(handover.leader[:, 2])),
                          start) as follower:
        controller, given = follower.controller, []

        def spied(name):
            move = getattr(controller, name)

            def spy(wrist=None):
                given.append((name, wrist))
                return move(wrist)
            return spy

        for name in ("go_to_rest", "carry"):
            setattr(controller, name, spied(name))
        follower.start_clock(0.0)
        follower.live_command(start)  # no sample yet
        for k in range(12):  # a hand standing still, at 120 Hz
            seen = follower.sample(k / 120.0, start + [0.0, 0.0, 0.001 * k]).position.copy()
        follower.live_command(start)
        for k in range(12, 12 + int(0.4 * 120)):  # 0.4 s with no measurement
            predicted = follower.sample(k / 120.0, None).position
        follower.start_clock(k / 120.0)
        assert np.linalg.norm(predicted - seen) > 1e-3  # the filter's prediction drifts
        follower.scene.let_go()
        follower.scene.robot_grip = -1  # as if the robot held the object alone
        try:
            follower.live_command(start)
            follower.start_clock(11 / 120.0 + 2.0)  # long after, the stream gone
            follower.live_command(start)
        finally:
            follower.scene.robot_grip = None
        # A reach given up, the hand on its way back (not yet at rest), the movement not over.
        follower.record = types.SimpleNamespace(gate_phase="handover", engaged=False,
                                                command=np.zeros(3), position=start,
                                                t=follower.t)
        controller._back_offs = RobotConfig().back_off_retries + 1
        controller.target = controller.rest_position + [0.0, 0.0, 0.05]
        follower.live_command(start)
        assert controller.given_up
        follower.record.gate_phase = "idle"
        follower.live_command(start)
        assert not controller.given_up  # the movement over: a new reach may begin
    assert [name for name, _ in given] == (["go_to_rest"] * 2 + ["carry"] * 2
                                           + ["go_to_rest"] * 2)
    for k, perceived in enumerate((False, True, True, True, True, True)):
        assert np.array_equal(given[k][1], seen) == perceived, k
        assert np.all(np.isnan(given[k][1])) != perceived, k


def test_a_touch_between_control_ticks_is_a_contact(trained_model, held_out, kit):
    """The monitor read the contacts of the physics step just before each control tick, one
    step in 2.4: a touch in an earlier step went unseen. A touch in any step of the trial now
    counts, at the tick that follows it (or the trial's end), in replay's clock and in live's
    (``catch_up``, then a tick); a touch before the trial began is not the trial's."""
    from sim.robot.embodiment import EmbodiedFollower

    handover = held_out.with_label("handover")[0]
    start = handover.leader[0]
    ticks, ends = [], []

    class Ticks:
        def tick(self, t, follower):
            ticks.append((follower.physics_steps, t))

        def trial_end(self, t, monitor):  # as the tracer logs the trial's last events
            ends.append((t, monitor.contact_t))

    with EmbodiedFollower(trained_model, kit, float(np.nanmin(handover.leader[:, 2])), start,
                          tracer=Ticks()) as follower:
        touch_at = set()
        follower.scene.robot_touches_person = lambda: follower.physics_steps in touch_at
        follower.start_clock(0.0)
        # Replay's clock: a touch after step 6 only; step 7 follows before a tick reads.
        touch_at.add(6)
        monitor = follower.begin_trial("handover")
        follower.advance(0.1, start)
        follower.end_trial()
        tick_steps = [steps for steps, _ in ticks]
        assert 6 not in tick_steps  # the premise: no tick read step 6's contacts
        first_after = min(t for steps, t in ticks if steps > 6)
        assert monitor.outcome() == "contact" and monitor.contact_t == first_after
        # Live's clock: the physics catches up (a touch in its second step), then a tick.
        touch_at.clear()
        steps = follower.physics_steps
        touch_at.add(steps + 2)
        live = follower.begin_trial("handover")
        follower.catch_up(follower.t + 4.0 / 240.0)
        assert follower.physics_steps == steps + 4 and math.isnan(live.contact_t)
        follower.live_command(start)
        assert live.outcome() == "contact"
        follower.end_trial()
        # A touch in the steps after a trial's last tick is that trial's, not the next one's.
        touch_at.clear()
        ticks.clear()
        last = follower.begin_trial("handover")
        follower.advance(follower.t + 0.05, start)
        touch_at.add(follower.physics_steps + 1)
        follower.catch_up(follower.t + 1.0 / 240.0)  # one physics step, no tick
        follower.end_trial()
        assert ends[-1] == (follower.t, follower.t)  # the trace hears of it
        following = follower.begin_trial("handover")
        follower.advance(follower.t + 0.05, start)
        follower.end_trial()
    assert last.outcome() == "contact" and following.outcome() == "timeout"


class _ObjectWatch:
    """A tracer's ``tick``: who holds the object, where it is and how deep in the tower."""

    def __init__(self):
        self.rows = []

    def tick(self, t, follower):
        scene = follower.scene
        self.rows.append((scene.holder(), scene.object_position(), scene.object_in_tower_m(),
                          scene.object_on_support(), scene.tower_top, scene.table_top))


def test_the_tower_stands_where_this_persons_placements_end(small_model, held_out):
    place, handover = held_out.with_label("place")[:2], held_out.with_label("handover")[0]
    stream = build_stream(small_model, [place[0], handover, place[1]], SceneConfig())
    ends = np.array([stream.wrist[last - 1] for trial, _, last, _ in stream.segments
                     if trial.label == "place"])
    where = placement_wrist(stream)
    np.testing.assert_allclose(where[:2], ends[:, :2].mean(axis=0))  # the median of two
    assert where[2] == ends[:, 2].min()
    assert placement_wrist(build_stream(small_model, [handover], SceneConfig())) is None


def test_the_person_sets_a_placement_down_on_the_tower(trained_model, held_out, kit):
    """The tower stood under the model's learned place point, the mean of the training
    partners', which dyad07's and dyad08's placements miss by 6.5 cm: the person carried the
    object into the tower's side and never set it down, in all 12 of their placements. It
    now stands where this person's placements end, and the object is let go just above it
    and comes to rest on it."""
    for place in [t for t in held_out.trials if t.label == "place"][:2]:
        watch = _ObjectWatch()
        assert replay_trials(trained_model, [place], kit=kit, tracer=watch)["outcome"] == \
            "stayed"
        let_go = [k for k, row in enumerate(watch.rows) if row[0] is None]
        assert let_go, place.trial_id
        # 0.3 s on, at 100 control ticks a second (the person takes it back after 0.5 s).
        holder, position, deep, on_support, top, _ = watch.rows[let_go[0] + 30]
        assert holder is None and on_support and deep < 0.002, place.trial_id
        base = position[2] - 0.5 * SceneConfig().object_height_m
        assert base == pytest.approx(top, abs=0.003), place.trial_id


def test_an_object_carried_into_the_tower_is_not_let_go_there(trained_model, dataset, kit,
                                                              monkeypatch):
    """Where the tower stands off this person's placements (a live session's, under the
    model's learned place point), the object carried into its side was let go there in
    dyad01_t05 and dyad02_t03, and thrown out of the world (it fell to z = -24 m and -9.5 m).
    The person now lets go only of an object clear of the tower's shape and over its top;
    nowhere does the object fall below the table."""
    import sim.replay.session as session

    monkeypatch.setattr(session, "placement_wrist", lambda stream: None)
    for trial in (t for t in dataset.trials if t.trial_id in ("dyad01_t05", "dyad02_t03")):
        watch = _ObjectWatch()
        replay_trials(trained_model, [trial], kit=kit, tracer=watch)
        table = watch.rows[0][5]
        assert min(row[1][2] for row in watch.rows) > table, trial.trial_id
        for before, after in zip(watch.rows[:-1], watch.rows[1:], strict=True):
            if before[0] == "person" and after[0] is None:  # let go at this tick
                assert before[2] <= OutcomeConfig().place_overlap_m, trial.trial_id


class _LetGoAfterTransfer(_ObjectWatch):
    """An observer that opens the robot's hand ``after_s`` (s) after the transfer (a drop),
    once, and watches the object on the floor and how near the robot's shapes come to it."""

    def __init__(self, after_s):
        super().__init__()
        self.after_s, self.opened, self.on_floor = after_s, False, []
        self.robot_to_floor_m = math.inf

    def tick(self, t, follower):
        from sim.robot._bullet import pybullet

        super().tick(t, follower)
        scene, monitor = follower.scene, follower.monitor
        # Closest points are measured whatever the collision filter lets collide.
        nearest = pybullet.getClosestPoints(scene.robot.robot, scene.floor, 1.0,
                                            physicsClientId=scene.client)
        self.robot_to_floor_m = min(self.robot_to_floor_m, *(p[8] for p in nearest))
        self.on_floor.append(scene.object_on_floor())
        if (not self.opened and monitor is not None and not math.isnan(monitor.transfer_t)
                and t >= monitor.transfer_t + self.after_s):
            scene.open_hand()
            self.opened = True


def test_an_object_dropped_comes_to_rest_on_the_floor_and_is_a_drop(trained_model, held_out,
                                                                     kit):
    """The scene had no floor: an object dropped beside the table fell for ever, in the
    physics and in the trace. Here the robot lets go of it as it carries it back, 0.3 s after
    the transfer: it fell to z = -28 m by the trial's end; it now lands on the floor at z = 0
    and stays there. The trial is still a drop, nothing counts as the robot touching the
    person, and the robot, its feet included, stays well clear of the floor."""
    handover = held_out.with_label("handover")[0]
    watch = _LetGoAfterTransfer(0.3)
    result = replay_trials(trained_model, [handover], kit=kit, tracer=watch)
    assert watch.opened and result["outcome"] == "drop" and result["contact_time"] is None
    assert summarise_replays([result])["touched_person"] == 0
    heights = np.array([row[1][2] for row in watch.rows])
    radius, half = SceneConfig().object_radius_m, 0.5 * SceneConfig().object_height_m
    # Never through the floor (landing at 4 m/s it sinks 7 mm into it for a step); at the end
    # lying on it, on its side or upright, at rest.
    assert heights.min() > radius - 0.01
    assert watch.on_floor[-1] and min(abs(heights[-1] - radius), abs(heights[-1] - half)) < 0.002
    np.testing.assert_allclose(heights[-50:], heights[-1], atol=0.002)
    assert watch.robot_to_floor_m > 0.15
