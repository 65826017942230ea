"""Importers: the real KTH handover sample, and Motive exports written to the documented format."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from dynamics.errors import DataError
from sim.cli import main
from sim.data.importers.kth import import_kth, pair_of, read_handover
from sim.data.importers.motive import import_motive, read_motive
from sim.data.recordings import (
    dataset_hash,
    frame_aligned,
    frame_warning,
    read_dataset,
    write_dataset,
)
from sim.data.stats import segment_wrist

ROOT = Path(__file__).resolve().parents[1]
#: The real KTH sample lives in the project's shared/ folder, beside the checkout.
KTH_SOURCE = ROOT.parent / "shared" / "data" / "kth-handover-sample"
SHIPPED_KTH = ROOT / "datasets" / "kth-sample"
G, T = "giver_RHand_pose_saved.csv", "taker_RHand_pose_saved.csv"
KTH_FILES = ("giver_RHand_pose_saved.csv", "taker_RHand_pose_saved.csv", "baton_pose_saved.csv",
             "giver_chest_pose_saved.csv", "taker_chest_pose_saved.csv")


@pytest.fixture(scope="module")
def kth_source():
    """The real KTH sample (shared data of the development machine); skipped where absent."""
    if not KTH_SOURCE.is_dir():
        pytest.skip("the KTH sample is not available on this machine")
    return KTH_SOURCE


@pytest.fixture(scope="module")
def kth_dataset(kth_source, tmp_path_factory):
    out = import_kth(kth_source, tmp_path_factory.mktemp("kth") / "out")
    return out, read_dataset(out)


def test_kth_sample_imports_with_the_documented_facts(kth_dataset):
    _, dataset = kth_dataset
    (trial,) = dataset.trials
    # Cut at the exchange: 422 of the recording's 801 samples.
    assert trial.label == "handover" and trial.subject == "kth" and trial.n_steps == 422
    assert trial.t[-1] == pytest.approx(421 / 120, abs=1e-4)
    assert not np.isnan(trial.leader).any() and trial.follower is not None
    assert dataset.metadata["frame"]["yaw_deg_by_trial"] == {trial.trial_id: 86.5664}
    assert dataset.metadata["frame"]["translation_m_by_trial"] == {
        trial.trial_id: [-0.115165, -0.036707, 0.0]}
    assert dataset.metadata["exchange_by_trial"] == {trial.trial_id: {
        "t_s": 3.508333, "hands_m": 0.4127, "found_in": "both hands on the baton"}}
    # +y from giver to taker, z up: the taker sits at larger y, wrists at table-top heights.
    assert np.mean(trial.follower[:, 1]) - np.mean(trial.leader[:, 1]) > 0.5
    assert 0.6 < np.median(trial.leader[:, 2]) < 1.3
    # The leader's peak speed the README gives (the segmented motion's, as `dataset stats`
    # reports it): the reach's, 0.69 m/s; the whole recording's is the retraction's, 1.38.
    assert segment_wrist(trial)[0].peak_speed == pytest.approx(0.69, abs=0.01)


def test_kth_trial_ends_at_the_exchange_so_the_main_motion_is_the_reach(kth_source,
                                                                         kth_dataset, tmp_path):
    # The whole recording went on 3.2 s after the exchange, and its main motion, which every
    # segmentation picks, was the giver's retraction: training learned the rest pose after
    # it as the handover point, 0.46 m from the giver's hand at the exchange, without a word.
    _, dataset = kth_dataset
    (cut,) = dataset.trials
    (whole,) = read_dataset(import_kth(kth_source, tmp_path / "whole", whole=True)).trials
    assert whole.n_steps == 801
    np.testing.assert_array_equal(cut.leader, whole.leader[:cut.n_steps])
    np.testing.assert_array_equal(cut.follower, whole.follower[:cut.n_steps])
    distance = np.linalg.norm(whole.leader - whole.follower, axis=1)
    # The last sample kept is where the hands are closest, about a baton's length apart.
    assert distance[cut.n_steps - 1] == distance.min() and distance.min() < 0.45

    def reach(trial):
        segment = segment_wrist(trial)[0]
        k = [int(np.searchsorted(trial.t, time)) for time in (segment.onset_t,
                                                               segment.arrival_t)]
        return distance[k[0]], distance[k[1]], segment

    start, end, segment = reach(cut)
    assert end < 0.45 < 0.9 < start and segment.arrival_t <= cut.t[-1]
    start, end, _ = reach(whole)
    assert start < 0.45 < 0.9 < end
    metadata = json.loads((tmp_path / "whole" / "dataset.json").read_text())
    assert metadata["cut"] is None and metadata["exchange_by_trial"][whole.trial_id][
        "t_s"] == 3.508333


def _edit_hands(folder, edit):
    """Rewrite the giver's and the taker's hand files of ``folder`` with ``edit(g, t)`` of
    their positions ``(801, 3)`` (m; NaN written as an empty cell), in place."""
    hands = {}
    for name in (G, T):
        lines = (folder / name).read_text().splitlines()
        rows = [line.split(",") for line in lines[1:]]
        hands[name] = (lines[0], rows, np.array([[float(c) for c in r[:3]] for r in rows]))
    edit(hands[G][2], hands[T][2])
    for name, (header, rows, xyz) in hands.items():
        for row, point in zip(rows, xyz, strict=True):
            row[:3] = ["" if np.isnan(v) else repr(float(v)) for v in point]
        (folder / name).write_text("\n".join([header] + [",".join(r) for r in rows]) + "\n")


def _taker_near(g, t, rows, gap_m):
    """Bring the taker's hand to ``gap_m`` of the giver's over ``rows``, smoothly (a bump)."""
    u = np.linspace(-1.0, 1.0, len(rows))
    bump = (1.0 - u**2)[:, None]
    away = t[rows] - g[rows]
    distance = np.linalg.norm(away, axis=1, keepdims=True)
    t[rows] = g[rows] + away * (1.0 - bump * (1.0 - gap_m / distance))


def _start_close(g, t):
    # The recording begins at the previous handover's end: the taker's hand 0.35 m from
    # the giver's, moving back to where the sample has it over 0.5 s.
    s = np.linspace(0.0, 1.0, 60)[:, None]
    t[:60] = (g[:60] + [0.0, 0.35, 0.0]) * (1.0 - s) + t[60] * s


@pytest.mark.parametrize("edit", [
    # One frame of the giver's hand frame on the taker's, early in the reach: the raw
    # distances' least (0 m there) would cut the trial at line 150.
    lambda g, t: g.__setitem__(149, t[149]),
    # The same beside a gap of the taker's hand: a median over the window's few samples
    # seen let the swapped frame be the exchange, the trial cut to 1.2 s.
    lambda g, t: (t.__setitem__(slice(140, 153), np.nan), g.__setitem__(153, t[153])),
    # The hands close at the recording's start: its least distance was its first sample.
    _start_close,
    # The hands pass 2 cm closer again after the exchange, the baton in the taker's hand: the
    # least distance of the recording kept the retraction.
    lambda g, t: _taker_near(g, t, np.arange(560, 640), 0.39),
], ids=["swap", "swap beside a gap", "close at the start", "second pass after"])
def test_kth_exchange_is_where_both_hands_hold_the_baton(kth_source, tmp_path, edit):
    folder = _copy_kth(kth_source, tmp_path / "h")
    _edit_hands(folder, edit)
    (trial,) = read_dataset(import_kth(folder, tmp_path / "out")).trials
    assert trial.n_steps == 422


def test_kth_exchange_without_the_baton_or_its_sight(kth_source, tmp_path):
    # No baton file: the whole recording is searched, the same exchange found.
    folder = _copy_kth(kth_source, tmp_path / "h")
    (folder / "baton_pose_saved.csv").unlink()
    out = import_kth(folder, tmp_path / "out")
    (trial,) = read_dataset(out).trials
    assert trial.n_steps == 422
    exchange = json.loads((out / "dataset.json").read_text())["exchange_by_trial"]["h"]
    assert exchange["found_in"] == "the whole recording"
    # The taker's hand hidden over the raw closest approach: the trial ends at a sample
    # where both are seen (it ended on 65 samples of a missing follower).
    folder = _copy_kth(kth_source, tmp_path / "hidden")
    _edit_hands(folder, lambda g, t: t.__setitem__(slice(400, 470), np.nan))
    (trial,) = read_dataset(import_kth(folder, tmp_path / "out2")).trials
    assert np.isfinite(trial.follower[-1]).all() and np.isfinite(trial.leader[-1]).all()
    assert 3.0 < trial.t[-1] < 3.9


def test_kth_hands_that_do_not_approach_before_the_exchange_are_refused(kth_source,
                                                                         tmp_path):
    # Without the baton the whole recording is searched, and hands close at its start are
    # its closest: cut there, the trial would be a handover with no approach.
    folder = _copy_kth(kth_source, tmp_path / "h")
    (folder / "baton_pose_saved.csv").unlink()
    _edit_hands(folder, _start_close)
    with pytest.raises(DataError, match=rf"{G}, line \d+, field 'x': the hands come \S+ cm "
                                        r"closer before the exchange .*give --whole"):
        import_kth(folder, tmp_path / "out")


def test_kth_giver_still_before_the_exchange_is_refused(kth_source, tmp_path):
    # Nothing of a reach is recorded before the hands meet: cut there, the trial would be a
    # still hand, refused by training far from its source.
    folder = _copy_kth(kth_source, tmp_path / "h")
    lines = (folder / G).read_text().splitlines()
    lines[1:418] = [lines[417]] * 417
    (folder / G).write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=rf"{G}, line \d+, field 'x': the giver's hand moves "
                                        r"0 mm before the exchange .*give --whole"):
        import_kth(folder, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    assert main(["dataset", "import", "kth", str(folder), "-o", str(tmp_path / "o"),
                 "--whole"]) == 0


def test_kth_hands_meet_at_the_baton_and_the_baton_travels_with_them(kth_source, tmp_path):
    out = import_kth(kth_source, tmp_path / "whole", whole=True)
    (trial,) = read_dataset(out).trials
    frame = json.loads((out / "dataset.json").read_text())["frame"]
    baton = (read_handover(kth_source).baton
             @ _rotation_about_z(frame["yaw_deg_by_trial"][trial.trial_id]).T
             + frame["translation_m_by_trial"][trial.trial_id])
    distance = np.linalg.norm(trial.leader - trial.follower, axis=1)
    exchange = int(np.argmin(distance))
    # The hand frames hold the baton by its ends (a baton's length apart), the baton midway.
    midpoint = (trial.leader[exchange] + trial.follower[exchange]) / 2
    assert np.linalg.norm(midpoint - baton[exchange]) < 0.03
    assert 0.3 < distance[exchange] < 0.45 and distance.max() > 0.9
    to_giver = np.linalg.norm(baton - trial.leader, axis=1)
    to_taker = np.linalg.norm(baton - trial.follower, axis=1)
    assert to_giver[:120].std() < 0.02 and to_taker[-120:].std() < 0.02
    assert to_giver[:120].mean() < 0.25 and to_taker[-120:].mean() < 0.25
    assert to_taker[:120].mean() > 0.8 and to_giver[-120:].mean() > 0.8
    assert baton[-1, 1] - baton[0, 1] > 0.4


def test_shipped_kth_sample_is_the_conversion_and_round_trips(kth_dataset, tmp_path):
    out, dataset = kth_dataset
    assert dataset_hash(SHIPPED_KTH) == dataset_hash(out)
    assert (SHIPPED_KTH / "LICENSE").read_bytes() == (KTH_SOURCE / "LICENSE").read_bytes()
    write_dataset(tmp_path / "again", dataset.trials, dataset.metadata)
    assert dataset_hash(tmp_path / "again") == dataset_hash(out)


def test_kth_folder_of_handovers_with_progress(kth_source, tmp_path, capsys):
    for name in ("pair1/h01", "pair1/h02", "pair2/h01"):
        _copy_kth(kth_source, tmp_path / "src" / name)
    code = main(["dataset", "import", "kth", str(tmp_path / "src"), "-o", str(tmp_path / "o")])
    assert code == 0
    dataset = read_dataset(tmp_path / "o")
    assert [trial.trial_id for trial in dataset.trials] == ["pair1_h01", "pair1_h02",
                                                           "pair2_h01"]
    err = capsys.readouterr().err
    assert "[3/3] handover pair2_h01" in err
    assert [trial.subject for trial in dataset.trials] == ["pair1", "pair1", "pair2"]
    assert len(dataset.metadata["frame"]["yaw_deg_by_trial"]) == 3


def _copy_kth(kth_source, folder, reverse=False, moved=None):
    """A handover folder of the sample's files; ``reverse``: the sample handed back, the
    taker's files as the giver's and the other way round (KTH's ``handovers_reverse``);
    ``moved``: ``(yaw_deg, (3,) m)``, every position rotated about z by the angle and then
    shifted (the same handover elsewhere in another capture's frame)."""
    folder.mkdir(parents=True)
    swap = {"giver_": "taker_", "taker_": "giver_"}
    for file in KTH_FILES:
        name = swap[file[:6]] + file[6:] if reverse and file[:6] in swap else file
        if moved is None:
            shutil.copyfile(kth_source / file, folder / name)
            continue
        lines = (kth_source / file).read_text().splitlines()
        header = lines[0].split(",")
        rows = [line.split(",") for line in lines[1:] if line]
        columns = [header.index(axis) for axis in ("x", "y", "z")]
        xyz = np.array([[float(row[c]) for c in columns] for row in rows])
        xyz = xyz @ _rotation_about_z(moved[0]).T + np.asarray(moved[1])
        for row, point in zip(rows, xyz, strict=True):
            for c, value in zip(columns, point, strict=True):
                row[c] = repr(float(value))
        (folder / name).write_text("\n".join([lines[0]] + [",".join(r) for r in rows]) + "\n")
    return folder


def _exchange_point(trial):
    """The midpoint (m) of the two hands at their closest approach."""
    exchange = int(np.argmin(np.linalg.norm(trial.leader - trial.follower, axis=1)))
    return (trial.leader[exchange] + trial.follower[exchange]) / 2


def test_kth_forward_and_reverse_handovers_at_one_place_share_the_dyad_frame(kth_source,
                                                                             tmp_path):
    # Each handover was rotated about the capture's origin, not translated: the sample and
    # its reverse copy (the same handover at the same spot of the room) met at x = +0.149 m
    # and -0.149 m, 0.3 m apart, the further the spot from the origin the further apart.
    _copy_kth(kth_source, tmp_path / "src" / "handovers" / "h1")
    _copy_kth(kth_source, tmp_path / "src" / "handovers_reverse" / "h1", reverse=True)
    # The same handover 3 m and 2 m away from the origin of a capture turned by 40 degrees.
    _copy_kth(kth_source, tmp_path / "src" / "moved" / "h1", moved=(40.0, (3.0, -2.0, 0.0)))
    # Whole: the hands' midpoint averaged over the recording is near the chests' midpoint.
    dataset = read_dataset(import_kth(tmp_path / "src", tmp_path / "out", whole=True))
    forward, reverse, moved = dataset.trials
    assert reverse.trial_id == "handovers_reverse_h1" and moved.trial_id == "moved_h1"
    for trial in dataset.trials:
        # The giver at -y, the taker at +y, the dyad's centre (chest midpoint) at x = y = 0.
        assert np.mean(trial.leader[:, 1]) < -0.3 and np.mean(trial.follower[:, 1]) > 0.3
        assert np.all(np.abs(np.mean((trial.leader + trial.follower) / 2, axis=0)[:2]) < 0.05)
    # Moved in the room, the same handover is the same trial.
    np.testing.assert_allclose(moved.leader, forward.leader, atol=1e-5)
    np.testing.assert_allclose(moved.follower, forward.follower, atol=1e-5)
    # Handed back: the partners swap places about the same centre, so each hand is where the
    # other was, turned half a turn about that centre; the hands meet at the same spot, 5 cm
    # from the centre, seen from the other side ((x, y) -> (-x, -y)), within 1 mm.
    half_turn = np.diag([-1.0, -1.0, 1.0])
    np.testing.assert_allclose(reverse.leader, forward.follower @ half_turn, atol=1e-5)
    np.testing.assert_allclose(reverse.follower, forward.leader @ half_turn, atol=1e-5)
    np.testing.assert_allclose(_exchange_point(reverse), _exchange_point(forward) @ half_turn,
                               atol=1e-3)
    assert np.linalg.norm(_exchange_point(forward)[:2]) < 0.05
    translations = dataset.metadata["frame"]["translation_m_by_trial"]
    assert set(translations) == {"handovers_h1", "handovers_reverse_h1", "moved_h1"}
    assert all(len(t) == 3 and t[2] == 0.0 for t in translations.values())


def _rotation_about_z(yaw_deg):
    cos, sin = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    return np.array([[cos, -sin, 0.0], [sin, cos, 0.0], [0.0, 0.0, 1.0]])


def test_kth_layout_gives_each_pair_as_subject_and_aligns_each_handover(kth_source, tmp_path):
    # KTH's layout: PairN/SettingK/SetM/handovers[_reverse]/<handover>; pair 13 in two parts.
    # All had subject 'kth' (no subject-wise split possible), and one rotation for the whole
    # import: a reversed handover's giver-to-taker direction cancelled the others' (refused).
    set1 = tmp_path / "src" / "Pair1" / "Setting1" / "Set1"
    _copy_kth(kth_source, set1 / "handovers" / "handover_1")
    _copy_kth(kth_source, set1 / "handovers" / "handover_2")
    _copy_kth(kth_source, set1 / "handovers_reverse" / "handover_1", reverse=True)
    _copy_kth(kth_source, tmp_path / "src" / "Pair13_part2" / "Setting2" / "Set3" / "handovers"
              / "handover_1", reverse=True)
    assert main(["dataset", "import", "kth", str(tmp_path / "src"), "-o",
                 str(tmp_path / "o")]) == 0
    dataset = read_dataset(tmp_path / "o")
    assert [trial.subject for trial in dataset.trials] == ["Pair1", "Pair1", "Pair1", "Pair13"]
    for trial in dataset.trials:
        # The taker's chest (larger y) and wrist ahead of the giver's in every trial.
        assert np.mean(trial.follower[:, 1]) - np.mean(trial.leader[:, 1]) > 0.5
    yaws = dataset.metadata["frame"]["yaw_deg_by_trial"]
    assert yaws["Pair1_Setting1_Set1_handovers_reverse_handover_1"] == pytest.approx(
        yaws["Pair1_Setting1_Set1_handovers_handover_1"] - 180.0)
    assert main(["dataset", "import", "kth", str(set1), "-o", str(tmp_path / "one"),
                 "--subject", "P1"]) == 0
    assert read_dataset(tmp_path / "one").subjects == ("P1",)
    assert main(["dataset", "import", "kth", str(set1), "-o", str(tmp_path / "none"),
                 "--subject", ""]) == 2


def test_kth_pair_is_looked_for_at_or_under_the_source_only(kth_source, tmp_path):
    # Every ancestor of the resolved path was searched: data kept in a folder named pair2
    # made pair2 the subject of handovers outside any pair's folder of the dataset.
    kept = tmp_path / "pair2" / "kth"
    _copy_kth(kth_source, kept / "Setting1" / "handovers" / "h1")
    _copy_kth(kth_source, kept / "Pair5" / "Setting1" / "handovers" / "h1")
    dataset = read_dataset(import_kth(kept, tmp_path / "out"))
    assert [(t.trial_id, t.subject) for t in dataset.trials] == [
        ("Pair5_Setting1_handovers_h1", "Pair5"), ("Setting1_handovers_h1", "kth")]
    # The source itself counts: one pair's folder imported alone, or one handover in it.
    assert pair_of(kept / "Pair5" / "Setting1" / "handovers" / "h1", kept / "Pair5") == "Pair5"
    assert pair_of(kept / "Pair5" / "Setting1", kept / "Pair5" / "Setting1") is None
    assert pair_of(tmp_path / "pair2", tmp_path / "pair2") == "pair2"


@pytest.mark.parametrize(("edit", "message"), [
    (lambda f: (f / "taker_RHand_pose_saved.csv").unlink(),
     r"taker_RHand_pose_saved.csv: missing file"),
    (lambda f: (f / "giver_RHand_pose_saved.csv").write_text("x,y,q0\n1,2,3\n"),
     r"giver_RHand_pose_saved.csv, line 1, field 'z': missing column 'z'"),
    (lambda f: (f / "giver_RHand_pose_saved.csv").write_text("x,y,z\n1,2,3\n1,two,3\n"),
     r"line 3, field 'y': not a number: 'two'"),
    (lambda f: (f / "giver_RHand_pose_saved.csv").write_text("x,y,z\n1,2\n"),
     r"line 2, field 'z': 2 cells"),
    (lambda f: (f / "giver_RHand_pose_saved.csv").write_text("x,y,z\n1,2,3\n1,,2,3\n"),
     r"line 3: 4 cells, the header has 3 \(a stray delimiter"),
    (lambda f: (f / "giver_RHand_pose_saved.csv").write_text("x,y,z\n"),
     r"line 2: no samples"),
    (lambda f: (f / "taker_RHand_pose_saved.csv").write_text("x,y,z\n1,2,3\n"),
     r"taker_RHand_pose_saved.csv: 1 samples, giver_RHand_pose_saved.csv has 801"),
    (lambda f: (f / "giver_chest_pose_saved.csv").write_text("x,y,z\n1,2,3\n"),
     r"giver_chest_pose_saved.csv: 1 samples, giver_RHand_pose_saved.csv has 801"),
])
def test_kth_errors(kth_source, tmp_path, edit, message):
    folder = _copy_kth(kth_source, tmp_path / "h")
    edit(folder)
    with pytest.raises(DataError, match=message):
        import_kth(folder, tmp_path / "out")


def _scaled(path: Path, factor: float, row: int | None = None, value: str | None = None):
    """Multiply a pose file's x, y, z by ``factor``; with ``row``, put ``value`` in its x."""
    lines = path.read_text().splitlines()
    for k in range(1, len(lines)):
        cells = lines[k].split(",")
        cells[:3] = [f"{float(cell) * factor:.6f}" for cell in cells[:3]]
        if k == row:
            cells[0] = value
        lines[k] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")



@pytest.mark.parametrize(("edit", "message"), [
    # Each imported with exit 0, then refused by every reader of the dataset written (or, the
    # empty taker, written as a trial without a follower).
    (lambda f: _scaled(f / G, 1000.0), rf"{G}, line \d+, field 'leader_z': position 1\d{{3}}\.\d+ "
                                       r"looks like millimetres"),
    (lambda f: _scaled(f / T, 100.0), rf"{T}, line \d+, field 'follower_z': position "
                                      r"1\d\d\.\d+ looks like millimetres or centimetres"),
    (lambda f: _scaled(f / G, 1.0, 10, "1e300"), rf"{G}, line 11, field 'leader_\w': position "
                                                 r"\S+e\+299 looks like millimetres"),
    (lambda f: _scaled(f / G, 10.0), rf"{G}, line \d+, field 'leader': the leader wrist "
                                     r"moves at 1\d\.\d m/s.*10 times too large"),
    (lambda f: [(f / name).write_text("\n".join((f / name).read_text().splitlines()[:2]) + "\n")
                for name in KTH_FILES],
     rf"{G}, line 2, field 'leader_x': one leader sample"),
    (lambda f: (f / G).write_text("x,y,z\n" + "0.1,0.2,1.0\n" * 801),
     rf"{G}, line 2, field 'x': the giver's hand moves 0 mm"),
    (lambda f: (f / T).write_text("x,y,z\n" + ",,\n" * 801),
     rf"{T}, line 2, field 'x': no sample: every position cell is missing"),
    (lambda f: (f / G).write_text((f / G).read_text().replace(",", ";")),
     rf"{G}, line 1, field 'x': missing column 'x' \(header: x;y;z.*separated by semicolons"),
])
def test_kth_import_refuses_what_a_reader_would_naming_the_source(kth_source, tmp_path, edit,
                                                                  message):
    folder = _copy_kth(kth_source, tmp_path / "h")
    edit(folder)
    with pytest.raises(DataError, match=message):
        import_kth(folder, tmp_path / "out")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("subject", "message"), [
    ("", r"field 'subject': --subject '': empty"),
    (" p1 ", r"field 'subject': --subject ' p1 ': surrounding spaces"),
])
def test_an_import_subject_no_manifest_keeps_is_refused_before_reading(tmp_path, subject,
                                                                       message):
    # '' fell back to the folder name; ' p1 ' was refused after reading, naming a trial.
    leader, follower = motive_tracks()
    path = motive_export(tmp_path / "take.csv", leader, follower)
    with pytest.raises(DataError, match=message):
        import_kth(tmp_path / "missing", tmp_path / "kth", subject=subject)
    with pytest.raises(DataError, match=message):
        import_motive([path], tmp_path / "motive", "LeaderWrist", "FollowerWrist", "handover",
                      subject=subject)


def test_kth_folders_that_make_one_trial_id_are_named(kth_source, tmp_path):
    # "h 1" and "h_1" both make the trial id h_1: once refused without saying which folders.
    for name in ("h 1", "h_1"):
        _copy_kth(kth_source, tmp_path / "src" / name)
    with pytest.raises(DataError, match=r"src/h_1, field 'trial_id': its trial id 'h_1' is "
                                        r"already taken by .*src/h 1: rename one"):
        import_kth(tmp_path / "src", tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_kth_source_without_handovers(tmp_path):
    with pytest.raises(DataError, match=r"no KTH handover folder"):
        import_kth(tmp_path, tmp_path / "out")
    with pytest.raises(DataError, match=r"not a folder"):
        import_kth(tmp_path / "missing", tmp_path / "out")


# --- Motive -------------------------------------------------------------------------------------

METADATA_ROW = ("Format Version,1.23,Take Name,{take},Take Notes,,Capture Frame Rate,120.000000,"
                "Export Frame Rate,120.000000,Capture Start Time,2019-03-01 10.00.00.000 AM,"
                "Total Frames in Take,{n},Total Exported Frames,{n},Rotation Type,Quaternion,"
                "Length Units,{units},Coordinate Space,Global")


def motive_export(path: Path, leader_m: np.ndarray, follower_m: np.ndarray, units="Millimeters",
                  occluded=(), metadata=None, time_step=1 / 120) -> Path:
    """Write a Motive 1.23 export: the leader as a rigid body (rotation, position, mean marker
    error), the follower as a labelled marker, plus an unlabelled marker; blank = occluded."""
    scale = {"Meters": 1.0, "Centimeters": 100.0, "Millimeters": 1000.0}[units]
    n = leader_m.shape[0]
    columns = ([("Rigid Body", "LeaderWrist", "1", "Rotation", axis) for axis in "XYZW"]
               + [("Rigid Body", "LeaderWrist", "1", "Position", axis) for axis in "XYZ"]
               + [("Rigid Body", "LeaderWrist", "1", "Mean Marker Error", "")]
               + [("Marker", "FollowerWrist", "2", "Position", axis) for axis in "XYZ"]
               + [("Marker", "Unlabeled 1000", "3", "Position", axis) for axis in "XYZ"])
    lines = [metadata or METADATA_ROW.format(take=path.stem, n=n, units=units), ""]
    for label, index in (("Type", 0), ("Name", 1), ("ID", 2)):
        lines.append(",".join(["", label, *(column[index] for column in columns)]))
    lines.append(",".join(["", "", *(column[3] for column in columns)]))
    lines.append(",".join(["Frame", "Time (Seconds)", *(column[4] for column in columns)]))
    for k in range(n):
        leader = "" if k in occluded else ",".join(f"{v * scale:.6f}" for v in leader_m[k])
        leader = leader or ",,"
        cells = [str(k), f"{k * time_step:.6f}", "0.0", "0.0", "0.0", "1.0", leader, "0.0003",
                 ",".join(f"{v * scale:.6f}" for v in follower_m[k]), "1.0,2.0,3.0"]
        lines.append(",".join(cells))
    path.write_text("\r\n".join(lines) + "\r\n")
    return path


def motive_tracks(n=60):
    """Leader from Motive X = -0.5 toward +0.1, follower resting at X = +0.5; Y is height."""
    s = np.linspace(0.0, 1.0, n)
    leader = np.column_stack([-0.5 + 0.6 * s, 0.80 + 0.15 * s, 0.10 + 0.02 * s])
    follower = np.column_stack([np.full(n, 0.5), np.full(n, 0.78), np.full(n, -0.12)])
    return leader, follower


def test_motive_units_axes_and_occlusions(tmp_path):
    leader, follower = motive_tracks()
    path = motive_export(tmp_path / "take1.csv", leader, follower, occluded=(5, 6))
    take = read_motive(path, "LeaderWrist", "FollowerWrist")
    np.testing.assert_allclose(take.leader[0], leader[0], atol=1e-6)
    assert np.isnan(take.leader[5:7]).all() and not np.isnan(take.leader[7]).any()
    assert take.t[1] == pytest.approx(1 / 120, abs=1e-6)

    import_motive([path], tmp_path / "raw", "LeaderWrist", "FollowerWrist", "handover",
                  subject="p1", align=False)
    dataset = read_dataset(tmp_path / "raw")
    (trial,) = dataset.trials
    # Its dataset.json once said "+y from the leader toward the follower" of these axes too.
    frame = dataset.metadata["frame"]
    assert frame["aligned"] is False and "+y not aligned" in frame["axes"]
    assert not frame_aligned(dataset.metadata) and frame_warning(dataset) is not None
    # Y up -> z up: (x, y, z) -> (x, -z, y), in metres from millimetres.
    expected = np.column_stack([leader[:, 0], -leader[:, 2], leader[:, 1]])
    np.testing.assert_allclose(trial.leader[~np.isnan(trial.leader[:, 0])],
                               np.delete(expected, [5, 6], axis=0), atol=1e-5)
    assert np.isnan(trial.leader[5:7]).all()


def test_motive_alignment_puts_the_follower_at_positive_y(tmp_path, capsys):
    leader, follower = motive_tracks()
    (tmp_path / "src").mkdir()
    motive_export(tmp_path / "src" / "h1.csv", leader, follower)
    motive_export(tmp_path / "src" / "h2.csv", leader + 0.01, follower, units="Millimeters")
    code = main(["dataset", "import", "motive", str(tmp_path / "src"), "-o", str(tmp_path / "o"),
                 "--leader", "LeaderWrist", "--follower", "FollowerWrist", "--label", "place"])
    assert code == 0 and "[2/2] file h2" in capsys.readouterr().err
    dataset = read_dataset(tmp_path / "o")
    assert [t.trial_id for t in dataset.trials] == ["h1", "h2"]
    assert {t.subject for t in dataset.trials} == {"src"} and dataset.metadata["rate_hz"] == 120
    trial = dataset.trials[0]
    offset = np.nanmean(trial.follower - trial.leader, axis=0)
    assert offset[1] > 0.5 and abs(offset[0]) < 0.05
    np.testing.assert_allclose(trial.leader[:, 2], leader[:, 1], atol=1e-5)
    rotation = np.array(dataset.metadata["frame"]["source2dataset"])
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    # Appending keeps the recorded frame and adds the new label.
    motive_export(tmp_path / "h3.csv", leader + 0.02, follower)
    assert main(["dataset", "import", "motive", str(tmp_path / "h3.csv"), "-o",
                 str(tmp_path / "o"), "--leader", "LeaderWrist", "--follower", "FollowerWrist",
                 "--label", "handover", "--subject", "p2", "--append"]) == 0
    merged = read_dataset(tmp_path / "o")
    assert [t.label for t in merged.trials] == ["place", "place", "handover"]
    assert frame_aligned(dataset.metadata) and frame_aligned(merged.metadata)
    np.testing.assert_allclose(merged.trials[2].leader - trial.leader,
                               np.broadcast_to(np.full(3, 0.02) @ rotation.T,
                                               trial.leader.shape), atol=1e-5)
    # The same file again, a folder with no export, a folder already holding a dataset.
    again = ["dataset", "import", "motive", str(tmp_path / "h3.csv"), "-o", str(tmp_path / "o"),
             "--leader", "LeaderWrist", "--no-align", "--label", "place"]
    assert main([*again, "--append"]) == 2
    assert "h3.csv: already in the dataset in the output folder, as trial 'h3'" in (
        capsys.readouterr().err)
    (tmp_path / "empty").mkdir()
    assert main([*again[:3], str(tmp_path / "empty"), *again[4:]]) == 2
    assert "empty: no Motive CSV file (*.csv, any case, searched recursively) in this folder" in (
        capsys.readouterr().err)
    assert main(again) == 2
    assert "already holds a dataset; --overwrite replaces it (--append adds to it)" in (
        capsys.readouterr().err)
    assert len(read_dataset(tmp_path / "o")) == 3


def test_motive_append_refuses_another_up_axis(tmp_path, capsys):
    # The dataset's rotation was applied to exports of the other axis convention, and its
    # dataset.json then named the wrong one for every trial.
    leader, follower = motive_tracks()
    for k, name in enumerate(("a1", "a2")):
        motive_export(tmp_path / f"{name}.csv", leader + 0.01 * k, follower)
    common = ["-o", str(tmp_path / "o"), "--leader", "LeaderWrist", "--follower",
              "FollowerWrist"]
    assert main(["dataset", "import", "motive", str(tmp_path / "a1.csv"), *common, "--label",
                 "handover", "--up", "z"]) == 0
    capsys.readouterr()
    assert main(["dataset", "import", "motive", str(tmp_path / "a2.csv"), *common, "--label",
                 "place", "--append"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("resonance dataset import motive: error: ") and (
        "o/dataset.json, field 'frame': the dataset was imported from 'OptiTrack Motive export "
        "(Z up)', these files are read as 'OptiTrack Motive export (Y up)'") in err
    assert len(read_dataset(tmp_path / "o")) == 1
    assert main(["dataset", "import", "motive", str(tmp_path / "a2.csv"), *common, "--label",
                 "place", "--append", "--up", "z"]) == 0
    assert read_dataset(tmp_path / "o").metadata["frame"]["source_frame"] == (
        "OptiTrack Motive export (Z up)")


def test_motive_append_refuses_a_dataset_not_imported_from_motive(tmp_path, capsys):
    # Once appended to a synthetic dataset with an alignment of its own (two frames mixed,
    # dataset.json rewritten as a Motive frame); a KTH import was refused "with the same --up".
    from sim.data.synthetic import write_synthetic_dataset

    out = write_synthetic_dataset(tmp_path / "o", 0, n_dyads=1, trials_per_label=1)
    before = (out / "dataset.json").read_bytes()
    motive_export(tmp_path / "a.csv", *motive_tracks())
    assert main(["dataset", "import", "motive", str(tmp_path / "a.csv"), "-o", str(out),
                 "--leader", "LeaderWrist", "--follower", "FollowerWrist", "--label",
                 "handover", "--append"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].endswith(
        "o/dataset.json, field 'frame': the dataset in the output folder was not imported "
        "from Motive: --append adds to a Motive import only (--overwrite replaces it)")
    assert (out / "dataset.json").read_bytes() == before


def test_motive_takes_of_one_name_in_participant_folders_are_named_by_folder(tmp_path):
    """``P01/take1.csv`` beside ``P02/take1.csv`` (a folder per participant, the layout the
    subject's default reads) was refused as a trial-id clash. Such takes are now named by
    folder and file, in one import or appended to a dataset holding ``take1``; the same
    recording appended again is still refused, naming the trial it is."""
    leader, follower = motive_tracks()
    paths = []
    for k, folder in enumerate(("P01", "P02")):
        (tmp_path / folder).mkdir()
        paths.append(motive_export(tmp_path / folder / "take1.csv", leader + 0.01 * k,
                                   follower))
    out = tmp_path / "out"
    import_motive(paths, out, "LeaderWrist", "FollowerWrist", "handover")
    trials = read_dataset(out).trials
    assert [(t.trial_id, t.subject) for t in trials] == [("P01_take1", "P01"),
                                                         ("P02_take1", "P02")]
    # Appended: the file's name while no trial has it, then its folder's and file's.
    for k, folder in enumerate(("P03", "P04")):
        (tmp_path / folder).mkdir()
        take = motive_export(tmp_path / folder / "take1.csv", leader + 0.03 + 0.01 * k,
                             follower)
        import_motive([take], out, "LeaderWrist", "FollowerWrist", "place", append=True)
    assert [t.trial_id for t in read_dataset(out).trials] == [
        "P01_take1", "P02_take1", "take1", "P04_take1"]
    with pytest.raises(DataError, match="already in the dataset in the output folder, as "
                                        "trial 'P02_take1'"):
        import_motive([paths[1]], out, "LeaderWrist", "FollowerWrist", "handover",
                      append=True)


def test_a_motive_folder_imports_every_take_at_any_depth_and_case(tmp_path, capsys):
    # glob("*.csv") dropped take2.CSV and the takes of subfolders without a word (exit 0).
    leader, follower = motive_tracks()
    for k, name in enumerate(("P01/take1.csv", "P01/take2.CSV", "P01/day2/take1.csv",
                              "P02/take1.csv")):
        (tmp_path / "src" / name).parent.mkdir(parents=True, exist_ok=True)
        motive_export(tmp_path / "src" / name, leader + 0.01 * k, follower)
    (tmp_path / "src" / "notes.txt").write_text("not a take")
    # A dataset written inside the source is not read as takes.
    out = tmp_path / "src" / "out"
    common = ["-o", str(out), "--leader", "LeaderWrist", "--follower", "FollowerWrist",
              "--label", "handover"]
    for _ in range(2):
        assert main(["dataset", "import", "motive", str(tmp_path / "src"), *common,
                     "--overwrite"]) == 0
    rows = {trial.trial_id: trial.subject for trial in read_dataset(out).trials}
    assert rows == {"P01_day2_take1": "P01", "P01_take1": "P01", "take2": "P01",
                    "P02_take1": "P02"}
    # A participant's folder given itself: its own name is the subject of the takes in it.
    assert main(["dataset", "import", "motive", str(tmp_path / "src" / "P01"), *common,
                 "--overwrite"]) == 0
    rows = {trial.trial_id: trial.subject for trial in read_dataset(out).trials}
    assert rows == {"day2_take1": "day2", "P01_take1": "P01", "take2": "P01"}
    # ... and it says which subjects the folders under it gave (day2 may be one person's day).
    assert ("subjects from the folders under " + str(tmp_path / "src" / "P01") + ": day2 (1 "
            "take) (give --subject if they are one person's)") in capsys.readouterr().err


def test_a_motive_folder_follows_links_and_leaves_hidden_files_out(tmp_path):
    """A linked participant folder was left out without a word (rglob does not follow links
    on Python 3.11), and a notebook's hidden checkpoint copy of a take was imported as a
    second trial of the same recording."""
    leader, follower = motive_tracks()
    for name in ("src/P01/take1.csv", "src/P01/.ipynb_checkpoints/take1-checkpoint.csv",
                 "store/P03/take1.csv"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        motive_export(tmp_path / name, leader, follower)
    (tmp_path / "src" / "P03").symlink_to(tmp_path / "store" / "P03")
    (tmp_path / "src" / "loop").symlink_to(tmp_path / "src")  # a loop is read once
    out = tmp_path / "out"
    assert main(["dataset", "import", "motive", str(tmp_path / "src"), "-o", str(out),
                 "--leader", "LeaderWrist", "--follower", "FollowerWrist",
                 "--label", "handover"]) == 0
    rows = {trial.trial_id: trial.subject for trial in read_dataset(out).trials}
    assert rows == {"P01_take1": "P01", "P03_take1": "P03"}


def _motive_cm_from_mm(path):
    """A millimetre export that declares centimetres: every length 10 times too large."""
    path.write_text(path.read_text().replace("Length Units,Millimeters",
                                             "Length Units,Centimeters"))
    return path


@pytest.mark.parametrize(("write", "message"), [
    # Each imported with exit 0; the first three were then refused by every reader, the
    # centimetre declaration passed every check (wrists 10 m high, moving 5 m/s).
    (lambda p, leader, follower: motive_export(p, leader, follower, time_step=1 / 120 * 1000),
     r"take.csv, line 9, field 'Time \(Seconds\)': samples a median 8.333+ s apart: milli"),
    (lambda p, leader, follower: motive_export(p, leader[:1], follower[:1]),
     r"take.csv, line 8, field 'LeaderWrist': one leader sample"),
    # Times 0.4 us apart: refused by the writer naming neither the file nor the line.
    (lambda p, leader, follower: p.write_text(motive_export(p, leader, follower).read_text()
                                              .replace("\n1,0.008333,", "\n1,0.0000004,")),
     r"take.csv, line 9, field 'Time \(Seconds\)': times 0 and 4e-07 s collide at 6 decimals"),
    (lambda p, leader, follower: _motive_cm_from_mm(motive_export(p, leader, follower)),
     r"take.csv, line \d+, field 'LeaderWrist': the leader wrist moves at [\d.]+ m/s.*10 "
     r"times too large.*declares Length Units 'Centimeters'"),
])
def test_motive_import_refuses_what_a_reader_would_naming_the_export(tmp_path, write,
                                                                     message):
    leader, follower = motive_tracks(30)
    path = tmp_path / "take.csv"
    write(path, leader, follower)
    with pytest.raises(DataError, match=message):
        import_motive([path], tmp_path / "out", "LeaderWrist", "FollowerWrist", "handover")
    assert not (tmp_path / "out").exists()


def test_motive_subject_from_a_folder_name_with_spaces(tmp_path):
    # A folder "P01, day 2 " names the subject: quoted in the manifest, its trailing space
    # dropped (the manifest's cells are read stripped).
    (tmp_path / "P01, day 2 ").mkdir()
    path = motive_export(tmp_path / "P01, day 2 " / "t1.csv", *motive_tracks())
    import_motive([path], tmp_path / "out", "LeaderWrist", "FollowerWrist", "handover")
    assert read_dataset(tmp_path / "out").trials[0].subject == "P01, day 2"


def test_motive_times_keep_their_microseconds(tmp_path):
    # Written at the layout's 0.1 ms, a 360 Hz export's intervals came back 2.7 and 2.8 ms.
    path = motive_export(tmp_path / "fast.csv", *motive_tracks(), time_step=1 / 360)
    import_motive([path], tmp_path / "out", "LeaderWrist", "FollowerWrist", "handover")
    t = read_dataset(tmp_path / "out").trials[0].t
    np.testing.assert_allclose(np.diff(t), 1 / 360, atol=2e-6)


def test_motive_metres_and_centimetres_give_the_same_trial(tmp_path):
    leader, follower = motive_tracks()
    a = read_motive(motive_export(tmp_path / "m.csv", leader, follower, units="Meters"),
                    "LeaderWrist")
    b = read_motive(motive_export(tmp_path / "c.csv", leader, follower, units="Centimeters"),
                    "LeaderWrist")
    np.testing.assert_allclose(a.leader, b.leader, atol=1e-6)
    assert a.follower is None


def test_motive_centimetres_declared_as_metres_are_refused_at_import(tmp_path):
    # Once imported, and then refused by every command that read the trials back.
    leader, follower = motive_tracks()
    leader = leader - [-0.1, 0.8, 0.0]  # every coordinate within 50 cm of the origin
    path = motive_export(tmp_path / "take.csv", leader, follower - [0.0, 0.8, 0.0],
                         units="Centimeters")
    path.write_bytes(path.read_bytes().replace(b"Length Units,Centimeters",
                                               b"Length Units,Meters", 1))
    with pytest.raises(DataError, match=r"take.csv, line \d+, field 'LeaderWrist:X': "
                       r"LeaderWrist ranges over [\d.]+ m within the take: centimetres\? the "
                       r"export declares Length Units 'Meters'"):
        read_motive(path, "LeaderWrist")


@pytest.mark.parametrize(("rewrite", "message"), [
    (lambda text: text.replace("Format Version", "Frmat", 1),
     r"take.csv, line 1, field 'Frmat': not a Motive CSV export"),
    (lambda text: text.replace("Millimeters", "Furlongs", 1),
     r"line 1, field 'Length Units': unknown length units 'Furlongs'"),
    (lambda text: text.replace(",Length Units,Millimeters", "", 1),
     r"line 1, field 'LeaderWrist': positions up to .* look like millimetres or centimetres "
     r"but the export "
     r"declares no Length Units"),
    (lambda text: text.replace("\r\n,Name,", "\r\n,Nome,", 1),
     r"line 7, field 'Name': missing the 'Name' header row"),
    (lambda text: text.replace("Frame,Time (Seconds)", "Frm,Time (Seconds)", 1),
     r"field 'Frame': no 'Frame,Time,...' header row"),
    (lambda text: text.replace("Frame,Time (Seconds)", "Frame,Clock", 1),
     r"line 7, field 'Time \(Seconds\)': no 'Time \(Seconds\)' column"),
    (lambda text: text.replace("\r\n3,0.025000,", "\r\n3,,", 1),
     r"line 11, field 'Time \(Seconds\)': missing value"),
    (lambda text: text.replace("\r\n3,0.025000,", "\r\n3,,0.025000,", 1),
     r"line 11: \d+ cells, the header has \d+ \(a stray delimiter"),
    (lambda text: text.replace("\r\n3,0.025000,", "\r\n3,0.010000,", 1),
     r"line 11, field 'Time \(Seconds\)': time 0.01 on line 11 does not increase"),
    (lambda text: re.sub(r"\r\n3,0\.025000,0\.0,0\.0,0\.0,1\.0,[^,]*,",
                         "\r\n3,0.025000,0.0,0.0,0.0,1.0,oops,", text, count=1),
     r"line 11, field 'LeaderWrist:X': not a number: 'oops'"),
    (lambda text: text.split("\r\n0,0.000000")[0],
     r"line 8: no frames after the header"),
])
def test_motive_errors(tmp_path, rewrite, message):
    leader, follower = motive_tracks()
    path = motive_export(tmp_path / "take.csv", leader, follower)
    path.write_bytes(rewrite(path.read_bytes().decode()).encode())
    with pytest.raises(DataError, match=message):
        read_motive(path, "LeaderWrist", "FollowerWrist")


@pytest.mark.parametrize(("rate", "message"), [
    ("abc", r"take.csv, line 1, field 'Export Frame Rate': not a number: 'abc'"),
    ("0", r"take.csv, line 1, field 'Export Frame Rate': frame rate '0': expected a positive"),
    ("nan", r"take.csv, line 1, field 'Export Frame Rate': frame rate 'nan': expected a posit"),
])
def test_motive_frame_rate_that_is_not_a_rate(tmp_path, rate, message):
    # Once a traceback (float('abc')), or a dataset.json every later command refused.
    path = motive_export(tmp_path / "take.csv", *motive_tracks())
    path.write_bytes(path.read_bytes().replace(b"Export Frame Rate,120.000000",
                                               f"Export Frame Rate,{rate}".encode(), 1))
    with pytest.raises(DataError, match=message):
        import_motive([path], tmp_path / "out", "LeaderWrist", "FollowerWrist", "handover")
    assert not (tmp_path / "out").exists()


def test_motive_dataset_rate_only_when_every_file_agrees(tmp_path):
    leader, follower = motive_tracks()
    slow = METADATA_ROW.replace("Export Frame Rate,120.000000", "Export Frame Rate,100.0")
    motive_export(tmp_path / "a.csv", leader, follower)
    motive_export(tmp_path / "b.csv", leader, follower, time_step=0.01,
                  metadata=slow.format(take="b", n=len(leader), units="Millimeters"))
    import_motive([tmp_path / "a.csv"], tmp_path / "one", "LeaderWrist", "FollowerWrist",
                  "handover")
    assert read_dataset(tmp_path / "one").metadata["rate_hz"] == 120.0
    import_motive([tmp_path / "b.csv"], tmp_path / "one", "LeaderWrist", "FollowerWrist",
                  "place", append=True)
    import_motive([tmp_path / "a.csv", tmp_path / "b.csv"], tmp_path / "two", "LeaderWrist",
                  "FollowerWrist", "place")
    for name in ("one", "two"):
        assert "rate_hz" not in read_dataset(tmp_path / name).metadata


def test_a_track_missing_in_every_frame_is_refused_at_import(kth_source, tmp_path):
    # Imported without a word (Motive with --no-align; KTH), then refused by every reader as
    # "no leader sample"; with alignment, a NumPy warning and an error naming no file.
    leader, follower = motive_tracks()
    path = motive_export(tmp_path / "take.csv", leader, follower, occluded=range(len(leader)))
    for align in (True, False):
        with pytest.raises(DataError, match=r"take.csv, line 8, field 'LeaderWrist': no sample "
                                            r"of 'LeaderWrist' \(leader\): missing in every"):
            import_motive([path], tmp_path / "out", "LeaderWrist", "FollowerWrist",
                          "handover", align=align)
    folder = _copy_kth(kth_source, tmp_path / "h")
    (folder / "giver_RHand_pose_saved.csv").write_text("x,y,z\n" + "nan,nan,nan\n" * 801)
    with pytest.raises(DataError, match=r"giver_RHand_pose_saved.csv, line 2, field 'x': no "
                                        r"sample"):
        import_kth(folder, tmp_path / "kth")
    assert not (tmp_path / "out").exists() and not (tmp_path / "kth").exists()


def test_motive_unknown_name_lists_what_the_export_has(tmp_path):
    path = motive_export(tmp_path / "take.csv", *motive_tracks())
    with pytest.raises(DataError, match=r"line 4, field 'Wrist': no rigid body or marker named "
                                        r"'Wrist'.*FollowerWrist \(Marker\), LeaderWrist "
                                        r"\(Rigid Body\), Unlabeled 1000 \(Marker\)"):
        read_motive(path, "Wrist")


def test_motive_alignment_needs_a_follower(tmp_path):
    path = motive_export(tmp_path / "take.csv", *motive_tracks())
    with pytest.raises(DataError, match=r"field 'follower': .*needs --follower"):
        import_motive([path], tmp_path / "out", "LeaderWrist", None, "handover")
    # The leader's track given as the follower too: with --no-align it imported a follower
    # that is the leader's hand, with alignment it failed naming no track.
    for align in (True, False):
        with pytest.raises(DataError, match=r"field 'follower': the leader and the follower "
                                            r"are the same track 'LeaderWrist'"):
            import_motive([path], tmp_path / "out", "LeaderWrist", "LeaderWrist", "handover",
                          align=align)


def test_motive_cli_bad_input_exits_2_with_one_line(tmp_path, capsys):
    path = motive_export(tmp_path / "take.csv", *motive_tracks())
    path.write_bytes(path.read_bytes().replace(b"Millimeters", b"Inches", 1))
    code = main(["dataset", "import", "motive", str(path), "-o", str(tmp_path / "out"),
                 "--leader", "LeaderWrist", "--label", "place", "--no-align"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert err[0].startswith("resonance dataset import motive: error:") and "'Inches'" in err[0]


def test_alignment_refuses_partners_on_both_sides(tmp_path):
    from sim.data.importers.frames import yaw_alignment

    np.testing.assert_allclose(yaw_alignment(np.array([[1.0, 0.0, 0.3]])) @ [1.0, 0.0, 0.3],
                               [0.0, 1.0, 0.3], atol=1e-12)
    # The error said only "no consistent horizontal direction": now which recording put the
    # follower where.
    with pytest.raises(DataError, match=r"field 'frame': cannot tell where the follower is "
                                        r"relative to the leader: the follower is on one side "
                                        r"in a.csv, c.csv and on another in b.csv"):
        yaw_alignment(np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [1.0, 0.1, 0.0],
                                [np.nan] * 3]), ["a.csv", "b.csv", "c.csv", "d.csv"])
    with pytest.raises(DataError, match=r"no recording with both partners"):
        yaw_alignment(np.full((2, 3), np.nan))
    with pytest.raises(DataError, match=r"no Motive CSV file to import"):
        import_motive([], tmp_path / "out", "LeaderWrist", None, "place")
    with pytest.raises(DataError, match=r"field 'up': unknown up axis 'x'"):
        import_motive([tmp_path / "a.csv"], tmp_path / "out", "LeaderWrist", None, "place",
                      up_axis="x")


def test_a_cp1252_motive_export_imports_with_its_names(tmp_path):
    leader, follower = motive_tracks()
    path = motive_export(tmp_path / "take.csv", leader, follower)
    text = path.read_bytes().decode().replace("LeaderWrist", "PoignetMené")
    path.write_bytes(text.encode("cp1252"))
    take = read_motive(path, "PoignetMené", "FollowerWrist")
    np.testing.assert_allclose(take.leader[0], leader[0], atol=1e-6)


def test_a_byte_no_motive_encoding_decodes_is_one_line(tmp_path, capsys):
    path = motive_export(tmp_path / "take.csv", *motive_tracks())
    data = path.read_bytes().split(b"\r\n")
    data[9] = data[9] + b"\x81"
    path.write_bytes(b"\r\n".join(data))
    code = main(["dataset", "import", "motive", str(path), "-o", str(tmp_path / "out"),
                 "--leader", "LeaderWrist", "--label", "place", "--no-align"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert f"{path}, line 10: byte 0x81 is not cp1252 text" in err[0]


def test_a_non_utf8_kth_file_is_one_line(kth_source, tmp_path, capsys):
    import shutil

    source = tmp_path / "kth"
    shutil.copytree(kth_source, source)
    pose = next(source.rglob("giver_RHand_pose_saved.csv"))
    pose.write_bytes(pose.read_bytes().replace(b"\n", b"\n\xff", 1))
    assert main(["dataset", "import", "kth", str(source), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert f"{pose}, line 2: byte 0xff is not utf-8 text" in err[-1]
