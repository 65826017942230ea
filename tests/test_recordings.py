"""The trial layout: reading, writing, validation messages, subject-wise splitting."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dynamics.errors import DataError
from sim.data.recordings import (
    Dataset,
    Trial,
    dataset_hash,
    read_dataset,
    read_trial,
    split_by_subject,
    write_dataset,
)

HEADER = "t,leader_x,leader_y,leader_z,follower_x,follower_y,follower_z"


def make_trial(trial_id="a1", label="handover", subject="s1", n_steps=5, follower=True):
    # 0.3 m in 0.1 s steps: a reach at 0.75 m/s (faster is refused as lengths in the wrong unit).
    t = 10.0 + np.arange(n_steps) / 10.0
    leader = np.column_stack([np.linspace(0, 0.3, n_steps), np.full(n_steps, 0.1),
                              np.full(n_steps, 0.9)])
    return Trial(trial_id, label, subject, t, leader, leader + 0.5 if follower else None)


def write_layout(root, trial_text, manifest=None, metadata=None):
    (root / "trials").mkdir(parents=True, exist_ok=True)
    (root / "trials" / "a1.csv").write_text(trial_text)
    (root / "manifest.csv").write_text(
        manifest or "trial_id,label,subject,file\na1,handover,s1,trials/a1.csv\n")
    if metadata is not None:
        (root / "dataset.json").write_text(metadata)
    return root


def test_round_trip_keeps_values_nan_and_missing_follower(tmp_path):
    first = make_trial()
    leader = np.array(first.leader)
    leader[2] = np.nan
    trials = [Trial("a1", "handover", "s1", first.t, leader, first.follower),
              make_trial("b2", "place", "s2", follower=False)]
    write_dataset(tmp_path, trials, {"rate_hz": 120.0, "source": "test"})
    dataset = read_dataset(tmp_path)
    assert [trial.trial_id for trial in dataset.trials] == ["a1", "b2"]
    assert dataset.metadata["units"] == "m" and dataset.metadata["rate_hz"] == 120.0
    loaded = dataset.trials[0]
    np.testing.assert_allclose(loaded.t, first.t, atol=5e-5)
    np.testing.assert_array_equal(np.isnan(loaded.leader), np.isnan(leader))
    np.testing.assert_allclose(loaded.follower, first.follower, atol=5e-6)
    assert dataset.trials[1].follower is None and dataset.trials[1].label == "place"
    assert dataset.subjects == ("s1", "s2")
    assert not loaded.leader.flags.writeable and loaded.leader.dtype == np.float64


def test_subjects_with_commas_and_quotes_round_trip(tmp_path):
    # A Motive import names each subject after its folder, which may hold any character.
    subjects = ["P01, day 2", 'the "new" rig', "plain"]
    trials = [make_trial(f"a{k}", subject=subject) for k, subject in enumerate(subjects)]
    write_dataset(tmp_path, trials)
    assert [trial.subject for trial in read_dataset(tmp_path).trials] == subjects
    assert (tmp_path / "manifest.csv").read_text().splitlines()[3] == (
        "a2,handover,plain,trials/a2.csv")
    # What would not read back as itself (cells are read stripped, a row is a line): refused,
    # once written and then refused as an empty subject, or read back as another subject.
    for bad in (" ", "P01 ", "a\nb", "tab\there"):
        with pytest.raises(DataError, match=r"field 'subject': .*surrounding spaces or control"):
            make_trial(subject=bad)


def test_a_write_that_fails_leaves_the_dataset_there_as_it_was(tmp_path, monkeypatch):
    # A full disk (or an interrupt) on the third file of an overwrite left the old manifest
    # over two new trial files and the old rest: a mix read without a word.
    import os

    old = [make_trial(f"a{k}", subject="old") for k in range(4)]
    write_dataset(tmp_path, old)
    before = {path: path.read_bytes() for path in tmp_path.rglob("*") if path.is_file()}
    fdopen, calls = os.fdopen, []

    def full_disk(descriptor, *args, **kwargs):
        # Each staged file is opened so (sim.data.staging).
        calls.append(descriptor)
        if len(calls) == 3:
            os.close(descriptor)
            raise OSError(28, "No space left on device")
        return fdopen(descriptor, *args, **kwargs)

    monkeypatch.setattr(os, "fdopen", full_disk)
    new = [Trial(t.trial_id, t.label, "new", t.t, t.leader + 0.1, t.follower) for t in old]
    with pytest.raises(OSError, match="No space left"):
        write_dataset(tmp_path, new)
    monkeypatch.undo()
    assert {path: path.read_bytes() for path in tmp_path.rglob("*") if path.is_file()} == before
    assert {t.subject for t in read_dataset(tmp_path).trials} == {"old"}


def test_writing_is_deterministic_and_hash_tracks_content(tmp_path):
    write_dataset(tmp_path / "one", [make_trial()])
    write_dataset(tmp_path / "two", [make_trial()])
    assert dataset_hash(tmp_path / "one") == dataset_hash(tmp_path / "two")
    shifted = make_trial()
    write_dataset(tmp_path / "three", [Trial("a1", "handover", "s1", shifted.t,
                                             shifted.leader + 1e-4, shifted.follower)])
    assert dataset_hash(tmp_path / "three") != dataset_hash(tmp_path / "one")


@pytest.mark.parametrize("header", ["trial_id, label, subject, file",
                                    "\ufefffile,trial_id,label,subject"])
def test_hash_tracks_the_trial_files_of_any_manifest_read_dataset_reads(tmp_path, header):
    # With spaces after the commas, or a byte-order mark before a first column 'file', the
    # hash read no 'file' column and covered the manifest alone: a trial file changed, the
    # provenance did not.
    cells = ["a1", "handover", "s1", "trials/a1.csv"]
    row = ",".join(cells if header.startswith("trial_id") else cells[3:] + cells[:3])
    root = write_layout(tmp_path, f"{HEADER}\n0,0.1,0.2,0.9,,,\n1,0.1,0.2,0.9,,,\n",
                        manifest=f"{header}\n{row}\n")
    before = dataset_hash(root)
    (root / "trials" / "a1.csv").write_text(f"{HEADER}\n0,0.1,0.2,0.8,,,\n1,0.1,0.2,0.9,,,\n")
    assert read_dataset(root).trials[0].leader[0, 2] == 0.8
    assert dataset_hash(root) != before


def test_empty_cells_and_nan_are_missing_samples_and_extra_columns_ignored(tmp_path):
    text = f"{HEADER},note\n0.0,0.1,0.2,0.9,,,,x\n0.01,nan,0.2,0.9,,,,y\n0.02,0.1,0.2,0.9,,,,z\n"
    trial = read_trial(write_layout(tmp_path, text) / "trials" / "a1.csv", "a1", "place", "s1")
    assert trial.n_steps == 3 and np.isnan(trial.leader[1, 0])
    assert trial.follower is None


def test_a_walk_up_and_a_ghost_sample_are_not_centimetres(tmp_path):
    # A giver walking 8 m to the taker, and one stray sample 30 m off (a ghost marker), are
    # metres: what is refused is a range no wrist covers. (At 1.6 m/s: 8 m in 5 s.)
    walk = np.linspace(-8.0, 0.0, 200)
    rows = [f"{k / 40:.4f},0.1,{y:.4f},{30.0 if k == 50 else 0.9:.4f},,,"
            for k, y in enumerate(walk)]
    trial = read_trial(write_layout(tmp_path, "\n".join([HEADER, *rows]) + "\n") / "trials" /
                       "a1.csv", "a1", "handover", "s1")
    assert trial.leader[50, 2] == 30.0 and trial.leader[0, 1] == -8.0


def test_a_marker_swap_longer_than_the_cleaning_is_not_a_unit_error(tmp_path):
    """The speed check refused a real take whose marker swapped for 6 frames (0.25 m off for
    50 ms at 120 Hz: the cleaning's median replaces glitches of up to 5 samples), the whole
    dataset then unreadable. Only a speed over the limit for 0.1 s or more is refused."""
    t = np.arange(240) / 120.0
    x = 0.1 + 0.3 * np.clip((t - 0.5) / 1.0, 0.0, 1.0)  # a 0.3 m reach in 1 s
    x[100:106] += 0.25
    rows = [f"{tk:.4f},{xk:.5f},0.2,0.9,,," for tk, xk in zip(t, x, strict=True)]
    trial = read_trial(write_layout(tmp_path, "\n".join([HEADER, *rows]) + "\n") / "trials" /
                       "a1.csv", "a1", "handover", "s1")
    assert trial.leader[100, 0] == pytest.approx(x[100])


def test_follower_columns_absent(tmp_path):
    text = "t,leader_x,leader_y,leader_z\n0,0.1,0.2,0.9\n1,0.1,0.2,0.9\n"
    assert read_dataset(write_layout(tmp_path, text)).trials[0].follower is None


@pytest.mark.parametrize(("text", "message"), [
    ("", r"a1.csv, line 1: empty file"),
    ("t,leader_x,leader_y\n0,1,2\n", r"line 1, field 'leader_z': missing column 'leader_z'"),
    ("t,leader_x,leader_y,leader_z,leader_w\n0,1,2,3,4\n",
     r"line 1, field 'leader_w': unknown column 'leader_w'"),
    ("t,leader_x,leader_y,leader_z,follower_x\n0,1,2,3,4\n",
     r"field 'follower_y': missing column 'follower_y'"),
    ("t,t,leader_x,leader_y,leader_z\n0,0,1,2,3\n", r"line 1, field 't': duplicate column"),
    (f"{HEADER}\n", r"line 2: empty trial"),
    (f"{HEADER}\n0,0.1,abc,0.9,,,\n", r"line 2, field 'leader_y': not a number: 'abc'"),
    (f"{HEADER}\n0,0.1,0.2,inf,,,\n", r"line 2, field 'leader_z': infinite value"),
    (f"{HEADER}\n,0.1,0.2,0.9,,,\n", r"line 2, field 't': missing value"),
    (f"{HEADER}\n0,0.1,0.2\n", r"line 2, field 'leader_z': 3 cells"),
    (f"{HEADER}\n0,0.1,0.2,0.9,,,\n0,0.1,0.2,0.9,,,\n",
     r"line 3, field 't': duplicate timestamp: t=0 on line 3 after t=0 on line 2"),
    # One row (or one complete leader row) is no motion: evaluate and stats refused it, replay
    # read it as an undecided trial.
    (f"{HEADER}\n0,0.1,0.2,0.9,,,\n", r"line 2, field 'leader_x': one leader sample"),
    (f"{HEADER}\n0,,,,,,\n1,0.1,0.2,0.9,,,\n2,0.1,,0.9,,,\n",
     r"line 3, field 'leader_x': one leader sample"),
    # A 0.6 m reach in 0.3 s written in decimetres: 6 m in 0.3 s, the wrist at ~30 m/s.
    (f"{HEADER}\n" + "".join(f"{k / 10:.1f},{min(k, 3) * 2.0:.1f},0.1,0.9,,,\n"
                             for k in range(8)),
     r"line \d, field 'leader': the leader wrist moves at [\d.]+ m/s.*10 times too large"),
    (f"{HEADER}\n" + "".join(f"{k / 10:.1f},0.1,0.1,0.9,0.1,{min(k, 3) * 2.0:.1f},0.9\n"
                             for k in range(8)),
     r"field 'follower': the follower wrist moves at"),
    (f"{HEADER}\n1,0.1,0.2,0.9,,,\n0.5,0.1,0.2,0.9,,,\n",
     r"line 3, field 't': decreasing timestamp"),
    (f"{HEADER}\n0,120.0,250.0,900.0,,,\n", r"line 2, field 'leader_z': position 900 looks "
                                            r"like millimetres.*divide by 1000"),
    (f"{HEADER}\n0,,,,1,1,1\n", r"field 'leader_x': no leader sample"),
    # Wrong units that stay below the millimetre bound: read as metres and seconds, they gave
    # 90 m/s wrists, or trials of 0.0 s and coupling figures of 1e150 m.
    (f"{HEADER}\n0,0.1,-40.0,40.0,,,\n0.01,0.1,-30.0,41.0,,,\n0.02,0.1,-18.0,41.5,,,\n",
     r"line 4, field 'leader_y': leader_y ranges over 21.* m within the trial: centimetres\? "
     r".*\(divide by 100\)"),
    (f"{HEADER}\n0,0.1,0.2,0.9,,,\n8.3,0.1,0.2,0.9,,,\n16.7,0.1,0.2,0.9,,,\n",
     r"line 3, field 't': samples a median 8.35 s apart: milliseconds\? .*\(divide by 1000\)"),
])
def test_trial_file_errors_name_file_line_and_field(tmp_path, text, message):
    write_layout(tmp_path, text)
    with pytest.raises(DataError, match=message):
        read_dataset(tmp_path)


@pytest.mark.parametrize(("manifest", "message"), [
    ("trial_id,label,file\na1,handover,trials/a1.csv\n",
     r"manifest.csv, line 1, field 'subject': missing column 'subject'"),
    ("trial_id,label,subject,file\na1,giving,s1,trials/a1.csv\n",
     r"manifest.csv, line 2, field 'label': unknown label 'giving'"),
    ("trial_id,label,subject,file\na1,handover,s1,trials/zz.csv\n",
     r"manifest.csv, line 2, field 'file': trial file 'trials/zz.csv' not found"),
    ("trial_id,label,subject,file\na1,handover,,trials/a1.csv\n",
     r"manifest.csv, line 2, field 'subject': empty subject"),
    ("trial_id,label,subject,file\na1,handover,s1,trials/a1.csv\na1,place,s1,trials/a1.csv\n",
     r"manifest.csv, line 3, field 'trial_id': duplicate trial id 'a1' \(first on line 2\)"),
    ("trial_id,label,subject,file\na/1,handover,s1,trials/a1.csv\n",
     r"line 2, field 'trial_id': invalid trial id"),
    ("trial_id,label,subject,file\na1,handover\n", r"line 2, field 'subject': 2 cells"),
    ("trial_id,label,subject,file\n", r"manifest.csv, line 2: the manifest lists no trials"),
    ("trial_id,label,subject,file\na1,handover,s\t1,trials/a1.csv\n",
     r"manifest.csv, line 2, field 'subject': subject 's\\t1' holds control characters"),
])
def test_manifest_errors(tmp_path, manifest, message):
    write_layout(tmp_path, f"{HEADER}\n0,0.1,0.2,0.9,,,\n1,0.1,0.2,0.9,,,\n", manifest=manifest)
    with pytest.raises(DataError, match=message):
        read_dataset(tmp_path)


@pytest.mark.parametrize(("metadata", "message"), [
    ('{"units": "m",\n "rate_hz": }', r"dataset.json, line 2: invalid JSON"),
    ("[1, 2]", r"dataset.json, line 1: expected a JSON object"),
    ('{"units": "mm"}', r"dataset.json, field 'units': units 'mm'"),
    ('{"rate_hz": 0}', r"dataset.json, field 'rate_hz': rate_hz 0: expected a positive number"),
    ('{"rate_hz": -5}', r"dataset.json, field 'rate_hz': rate_hz -5"),
    ('{"rate_hz": "abc"}', r"dataset.json, field 'rate_hz': rate_hz 'abc'"),
    # Taken as aligned (a non-empty string is true) and as no frame at all.
    ('{"frame": {"aligned": "false"}}',
     r"dataset.json, field 'frame.aligned': frame.aligned 'false': expected true or false"),
    ('{"frame": "dyad"}', r"dataset.json, field 'frame': frame 'dyad': expected a JSON object"),
    ('{"rate_hz": true}', r"dataset.json, field 'rate_hz': rate_hz True"),
])
def test_dataset_json_errors(tmp_path, metadata, message):
    write_layout(tmp_path, f"{HEADER}\n0,0.1,0.2,0.9,,,\n", metadata=metadata)
    with pytest.raises(DataError, match=message):
        read_dataset(tmp_path)


@pytest.mark.parametrize("units", ["m", "metres", "Meters", " metre "])
def test_the_unit_may_be_written_out(tmp_path, units):
    """``"units": "metres"`` was refused as "units 'metres': the trial layout is in metres"
    (found by a reviewer acting as a lab)."""
    write_layout(tmp_path, f"{HEADER}\n0,0.1,0.2,0.9,,,\n1,0.1,0.2,0.9,,,\n",
                 metadata=json.dumps({"units": units}))
    assert read_dataset(tmp_path).trials[0].leader[0, 2] == 0.9
    write_layout(tmp_path, f"{HEADER}\n0,0.1,0.2,0.9,,,\n1,0.1,0.2,0.9,,,\n",
                 metadata=json.dumps({"units": ["m"]}))
    with pytest.raises(DataError, match=r"field 'units': units \['m'\]"):
        read_dataset(tmp_path)


def test_a_dataset_json_folder_is_refused(tmp_path):
    # Skipped as if absent: the dataset read without its metadata, without a word.
    write_layout(tmp_path, f"{HEADER}\n0,0.1,0.2,0.9,,,\n1,0.1,0.2,0.9,,,\n")
    (tmp_path / "dataset.json").mkdir()
    with pytest.raises(DataError, match=r"dataset.json: not a file \(a folder\?\)"):
        read_dataset(tmp_path)


def test_missing_manifest(tmp_path):
    with pytest.raises(DataError, match=r"no manifest.csv"):
        read_dataset(tmp_path)


def test_record_validation():
    trial = make_trial()
    with pytest.raises(DataError, match=r"field 'label': unknown label 'give'"):
        Trial("a", "give", "s", trial.t, trial.leader)
    with pytest.raises(DataError, match=r"'leader': trial a: leader must have shape \(5, 3\)"):
        Trial("a", "place", "s", trial.t, trial.leader[:, :2])
    with pytest.raises(DataError, match=r"field 't': .*strictly increasing"):
        Trial("a", "place", "s", trial.t[::-1], trial.leader)
    with pytest.raises(DataError, match=r"field 'trial_id': duplicate trial id 'a1'"):
        Dataset((trial, trial))
    with pytest.raises(DataError, match=r"times collide at 4 decimals"):
        dense = Trial("a", "place", "s", np.arange(5) * 1e-5, trial.leader)
        write_dataset("never-created", [dense])


def test_split_by_subject_never_shares_a_subject():
    trials = [make_trial(f"t{i}", ("handover", "place")[i % 2], f"s{i % 4}") for i in range(16)]
    dataset = Dataset(tuple(trials))
    train, test = split_by_subject(dataset, test_fraction=0.25, rng=np.random.default_rng(3))
    assert not set(train.subjects) & set(test.subjects)
    assert len(train) + len(test) == 16 and len(test.subjects) == 1
    train, test = split_by_subject(dataset, test_subjects=["s1", "s2"])
    assert test.subjects == ("s1", "s2") and train.subjects == ("s0", "s3")
    with pytest.raises(DataError, match=r"unknown test subject\(s\) s9"):
        split_by_subject(dataset, test_subjects=["s9"])
    with pytest.raises(DataError, match=r"training set would be empty"):
        split_by_subject(dataset, test_subjects=["s0", "s1", "s2", "s3"])
    with pytest.raises(DataError, match=r"at least 2 subjects, got 1"):
        split_by_subject(Dataset((trials[0],)), rng=np.random.default_rng(0))

