"""Every bad recording and every bad model bundle is refused with one line naming the file (and
the line and field where there are some) and exit code 2 from the command line, never a
traceback; nothing in a model file can run code (issue 14)."""

from __future__ import annotations

import json
import os
import pickle
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from test_importers import _copy_kth, motive_export, motive_tracks

from dynamics.errors import DataError, ModelFileError
from dynamics.modelfile import HEADER_KEY
from intent.bundle import load_handover_model, save_handover_model
from sim.cli import main
from sim.data.recordings import read_dataset, read_trial

HEADER = "t,leader_x,leader_y,leader_z,follower_x,follower_y,follower_z\n"


def _good_rows(n=40):
    return "".join(f"{k / 120:.4f},0.10,{0.2 + 0.002 * k:.4f},0.90,0.1,0.8,0.9\n"
                   for k in range(n))


def _dataset(root: Path, trial: bytes, manifest: str | None = None) -> Path:
    """A two-trial dataset whose first trial file holds ``trial`` (bytes)."""
    (root / "trials").mkdir(parents=True)
    (root / "trials" / "a.csv").write_bytes(trial)
    (root / "trials" / "b.csv").write_text(HEADER + _good_rows())
    (root / "manifest.csv").write_text(manifest if manifest is not None else (
        "trial_id,label,subject,file\na,handover,s1,trials/a.csv\nb,place,s1,trials/b.csv\n"))
    return root


def _one_line(capsys, command: str) -> str:
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1, captured.err
    assert err[0].startswith(f"resonance {command}: error: "), err[0]
    assert "Traceback" not in captured.err + captured.out
    return err[0]


# --- Recordings ---------------------------------------------------------------------------

_RANDOM = np.random.default_rng(7).bytes(3000)

RECORDINGS = [
    ("empty", b"", r"a.csv, line 1: empty file: expected a header row"),
    ("header only", HEADER.encode(), r"a.csv, line 2: empty trial: no samples after the header"),
    ("truncated last line", (HEADER + _good_rows() + "0.3400,0.10,0.2").encode(),
     r"a.csv, line 42, field 'leader_z': 3 cells, the header has 7"),
    ("semicolons", (HEADER + _good_rows()).replace(",", ";").encode(),
     r"a.csv, line 1, field 't': missing column 't' .*separated by semicolons"),
    ("tabs", (HEADER + _good_rows()).replace(",", "\t").encode(),
     r"a.csv, line 1, field 't': missing column 't' .*separated by tabs"),
    ("text in a number", (HEADER + _good_rows(5) + "0.5,0.1,abc,0.9,,,\n").encode(),
     r"a.csv, line 7, field 'leader_y': not a number: 'abc'"),
    ("text in a time", (HEADER + "zero,0.1,0.2,0.9,,,\n").encode(),
     r"a.csv, line 2, field 't': not a number: 'zero'"),
    ("random bytes", _RANDOM, r"a.csv, line \d+: byte 0x[0-9a-f]{2} is not utf-8 text"),
    ("non-UTF-8 byte", (HEADER + _good_rows(3)).encode() + b"0.5,0.1,0.2\xe9,0.9,,,\n",
     r"a.csv, line 5: byte 0xe9 is not utf-8 text"),
    ("NUL bytes", (HEADER + "0,\x00\x00,0.2,0.9,,,\n").encode(),
     r"a.csv, line 2, field 'leader_x': not a number"),
    ("a line of a million characters", HEADER.encode() + b"1" * (1 << 20) + b",0,0,0\n",
     r"a.csv, line 2: a line longer than 1048576 characters"),
    ("a huge cell", HEADER.encode() + b"1" * 200_000 + b",0,0,0,,,\n",
     r"a.csv, line 2: malformed CSV \(field larger than field limit"),
    ("an open quote", (HEADER + '0,"0.1,0.2,0.9,,,\n1,2,3,4,5,6,7\n').encode(),
     r"a.csv, line 2, field 'leader_y': 2 cells, the header has 7"),
    ("a stray delimiter", (HEADER + _good_rows(5) + "0.5,,0.1,0.2,0.9,0.1,0.8,0.9\n").encode(),
     r"a.csv, line 7: 8 cells, the header has 7 \(a stray delimiter would shift"),
    ("a trailing delimiter", (HEADER + _good_rows(5) + "0.5,0.1,0.2,0.9,0.1,0.8,0.9,\n").encode(),
     r"a.csv, line 7: 8 cells, the header has 7"),
    ("an underscore in a number", (HEADER + _good_rows(5) + "0.5,0.1,0_2,0.9,,,\n").encode(),
     r"a.csv, line 7, field 'leader_y': not a number: '0_2'"),
    ("renamed column", (HEADER.replace("leader_y", "leader_Y") + _good_rows()).encode(),
     r"a.csv, line 1, field 'leader_Y': unknown column 'leader_Y'"),
    ("missing column", (HEADER.replace("leader_z", "height") + _good_rows()).encode(),
     r"a.csv, line 1, field 'leader_z': missing column 'leader_z'"),
    ("duplicate timestamp", (HEADER + "0,0.1,0.2,0.9,,,\n0,0.1,0.2,0.9,,,\n").encode(),
     r"a.csv, line 3, field 't': duplicate timestamp"),
    ("out-of-order timestamp", (HEADER + "0,0.1,0.2,0.9,,,\n1,0.1,0.2,0.9,,,\n"
                                "0.5,0.1,0.2,0.9,,,\n").encode(),
     r"a.csv, line 4, field 't': decreasing timestamp"),
    ("infinite value", (HEADER + "0,0.1,inf,0.9,,,\n").encode(),
     r"a.csv, line 2, field 'leader_y': infinite value 'inf'"),
    ("millimetres", (HEADER + "0,100,200,900,,,\n0.01,101,200,900,,,\n").encode(),
     r"a.csv, line \d, field 'leader_z': position 900 looks like millimetres; the trial "
     r"layout is in metres \(divide by 1000\)"),
    # A wrist 90 cm up was told to divide by 1000.
    ("centimetres", (HEADER + "0,10,20,90,,,\n0.01,10.1,20,90,,,\n").encode(),
     r"a.csv, line \d, field 'leader_z': position 90 looks like millimetres or centimetres; "
     r"the trial layout is in metres \(divide by 1000 or 100\)"),
    ("every leader cell empty", (HEADER + "0,,,,,,\n0.01,,,,,,\n").encode(),
     r"a.csv, line 2, field 'leader_x': no leader sample"),
]


@pytest.mark.parametrize("case, content, message", RECORDINGS, ids=[c[0] for c in RECORDINGS])
def test_a_bad_recording_is_one_line_naming_file_line_and_field(tmp_path, capsys, case,
                                                                content, message):
    root = _dataset(tmp_path / "data", content)
    with pytest.raises(DataError, match=message):
        read_dataset(root)
    assert main(["dataset", "stats", str(root)]) == 2
    line = _one_line(capsys, "dataset stats")
    assert str(root / "trials" / "a.csv") in line


def test_a_utf8_byte_order_mark_is_not_part_of_the_header(tmp_path):
    root = _dataset(tmp_path / "data", ("\ufeff" + HEADER + _good_rows()).encode())
    assert read_dataset(root).trials[0].n_steps == 40


def test_carriage_return_line_ends_are_read(tmp_path):
    root = _dataset(tmp_path / "data", (HEADER + _good_rows()).replace("\n", "\r").encode())
    assert read_dataset(root).trials[0].n_steps == 40


MANIFESTS = [
    ("parent folder", "trial_id,label,subject,file\na,handover,s1,../outside.csv\n",
     r"manifest.csv, line 2, field 'file': trial file '../outside.csv' is outside the dataset "
     r"folder"),
    ("absolute path", "trial_id,label,subject,file\na,handover,s1,{outside}\n",
     r"manifest.csv, line 2, field 'file': trial file '.*outside.csv' is outside the dataset"),
    ("through a subfolder", "trial_id,label,subject,file\na,handover,s1,trials/../../outside.csv\n",
     r"manifest.csv, line 2, field 'file': trial file 'trials/../../outside.csv' is outside"),
    ("duplicate trial id", "trial_id,label,subject,file\nb,handover,s1,trials/a.csv\n"
     "b,place,s1,trials/b.csv\n",
     r"manifest.csv, line 3, field 'trial_id': duplicate trial id 'b' \(first on line 2\)"),
    # A row copied with a new id but the old file: one recording counted twice, silently.
    ("one file twice", "trial_id,label,subject,file\na,handover,s1,trials/a.csv\n"
     "b,place,s2,trials/./a.csv\n",
     r"manifest.csv, line 3, field 'file': trial file 'trials/./a.csv' is already listed on "
     r"line 2 \(trial a\)"),
    ("empty", "", r"manifest.csv, line 1, field 'trial_id': missing column 'trial_id'"),
    ("header only", "trial_id,label,subject,file\n", r"manifest.csv, line 2: the manifest lists "
     r"no trials"),
    ("binary", "\x00\x01", r"manifest.csv, line 1, field 'trial_id': missing column"),
    ("an extra cell", "trial_id,label,subject,file\na,handover,s1,x,trials/a.csv\n",
     r"manifest.csv, line 2: 5 cells, the header has 4"),
    ("unknown label", "trial_id,label,subject,file\na,give,s1,trials/a.csv\n",
     r"manifest.csv, line 2, field 'label': unknown label 'give'"),
]


@pytest.mark.parametrize("case, manifest, message", MANIFESTS, ids=[c[0] for c in MANIFESTS])
def test_a_bad_manifest_is_one_line(tmp_path, capsys, case, manifest, message):
    # The target exists: a manifest pointing outside its folder is refused as outside, not as
    # missing.
    outside = tmp_path / "outside.csv"
    outside.write_text(HEADER + _good_rows())
    root = _dataset(tmp_path / "data", (HEADER + _good_rows()).encode(),
                    manifest.format(outside=outside))
    with pytest.raises(DataError, match=message):
        read_dataset(root)
    assert main(["dataset", "stats", str(root)]) == 2
    assert str(root / "manifest.csv") in _one_line(capsys, "dataset stats")


def test_a_trial_file_linked_from_outside_the_folder_is_refused(tmp_path):
    outside = tmp_path / "outside.csv"
    outside.write_text(HEADER + _good_rows())
    root = _dataset(tmp_path / "data", b"")
    (root / "trials" / "a.csv").unlink()
    os.symlink(outside, root / "trials" / "a.csv")
    with pytest.raises(DataError, match=r"'trials/a.csv' is outside the dataset folder"):
        read_dataset(root)


def test_a_very_large_trial_is_streamed_with_bounded_memory(tmp_path):
    """20 000 samples with an ignored 1000-character note column: 20 MB of text. Read whole,
    the bytes, their decoded copy and the rows of cells came to several times the file;
    streamed, the reader holds the numbers (7 values and a line number a sample, 1.3 MB) and
    one line at a time."""
    path = tmp_path / "big.csv"
    note = "x" * 1000
    n = 20_000
    with path.open("w") as stream:
        stream.write(HEADER.rstrip("\n") + ",note\n")
        for k in range(n):
            stream.write(f"{k / 120:.4f},0.1,0.2,0.9,0.3,0.8,0.9,{note}\n")
    size = path.stat().st_size
    numbers = n * 8 * 8
    tracemalloc.start()
    try:
        trial = read_trial(path, "big", "place", "s1")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert trial.n_steps == n and size > 20_000_000
    assert peak < 6 * numbers < 0.5 * size, (peak, numbers, size)


def _motive(tmp_path, rewrite):
    path = motive_export(tmp_path / "take.csv", *motive_tracks())
    path.write_bytes(rewrite(path.read_bytes()))
    return path


MOTIVE = [
    ("cut short mid-row", lambda b: b[:len(b) - 40],
     r"take.csv, line 67, field '[XYZ]': cut short: the last frame has \d+ cells, the header 16"),
    ("cut short by whole frames", lambda b: b"\r\n".join(b.split(b"\r\n")[:-6]) + b"\r\n",
     r"take.csv, line 63: cut short: 55 frames, the export declares 60 \(Total Exported"),
    ("cut short in the header", lambda b: b[:b.index(b"Frame,Time")],
     r"take.csv, .*no 'Frame,Time,...' header row"),
    ("renamed position columns", lambda b: b.replace(b",Position,", b",Pos,"),
     r"take.csv, line 4, field 'LeaderWrist': no rigid body or marker named 'LeaderWrist'"),
    ("renamed time column", lambda b: b.replace(b"Time (Seconds)", b"Seconds"),
     r"take.csv, line 7, field 'Time \(Seconds\)': no 'Time \(Seconds\)' column"),
    ("random bytes", lambda b: _RANDOM, r"take.csv, line \d+: byte 0x[0-9a-f]{2} is not cp1252"),
    # Once the whole first row, hundreds of characters, was quoted as the field.
    ("saved with semicolons", lambda b: b.replace(b",", b";"),
     r"^resonance dataset import motive: error: \S+take.csv, line 1, field 'Format Version': "
     r"separated by semicolons, not commas as Motive exports are"),
]


@pytest.mark.parametrize("case, rewrite, message", MOTIVE, ids=[c[0] for c in MOTIVE])
def test_a_bad_motive_export_is_one_line(tmp_path, capsys, case, rewrite, message):
    path = _motive(tmp_path, rewrite)
    assert main(["dataset", "import", "motive", str(path), "-o", str(tmp_path / "out"),
                 "--leader", "LeaderWrist", "--follower", "FollowerWrist",
                 "--label", "handover"]) == 2
    line = _one_line(capsys, "dataset import motive")
    assert str(path) in line
    import re

    assert re.search(message, line), line
    assert not (tmp_path / "out").exists()


def test_a_motive_take_in_metres_declared_as_millimetres_is_one_line(tmp_path, capsys):
    """Its leader moved 0.6 mm over the take once converted, and was imported as such."""
    path = motive_export(tmp_path / "take.csv", *motive_tracks(), units="Meters")
    path.write_bytes(path.read_bytes().replace(b"Length Units,Meters",
                                               b"Length Units,Millimeters"))
    assert main(["dataset", "import", "motive", str(path), "-o", str(tmp_path / "out"),
                 "--leader", "LeaderWrist", "--label", "place", "--no-align"]) == 2
    assert (f"{path}, line 1, field 'LeaderWrist': LeaderWrist (leader) moves 0.588 mm over the "
            "whole take, a reach is tens of centimetres; the export declares Length Units "
            "'Millimeters'") in _one_line(capsys, "dataset import motive")
    assert not (tmp_path / "out").exists()


KTH = [
    ("cut short mid-row", "giver_RHand_pose_saved.csv",
     lambda b: b[:b.index(b"\n", len(b) // 2) + 4],
     r"giver_RHand_pose_saved.csv, line \d+, field '\w+': \d cells"),
    ("cut short by whole rows", "giver_RHand_pose_saved.csv",
     lambda b: b[:b.index(b"\n", len(b) // 2) + 1],
     r"taker_RHand_pose_saved.csv: 801 samples, giver_RHand_pose_saved.csv has \d+"),
    ("renamed columns", "taker_RHand_pose_saved.csv", lambda b: b.replace(b"x", b"X", 1),
     r"taker_RHand_pose_saved.csv, line 1, field 'x': missing column 'x'"),
    ("header only", "baton_pose_saved.csv", lambda b: b[:b.index(b"\n") + 1],
     r"baton_pose_saved.csv, line 2: no samples"),
]


@pytest.fixture(scope="module")
def kth_source():
    from test_importers import KTH_SOURCE

    if not KTH_SOURCE.is_dir():
        pytest.skip("the KTH sample is not available on this machine")
    return KTH_SOURCE


@pytest.mark.parametrize("case, name, rewrite, message", KTH, ids=[c[0] for c in KTH])
def test_a_bad_kth_export_is_one_line(kth_source, tmp_path, capsys, case, name, rewrite,
                                      message):
    import re

    folder = _copy_kth(kth_source, tmp_path / "source" / "h1")
    (folder / name).write_bytes(rewrite((folder / name).read_bytes()))
    assert main(["dataset", "import", "kth", str(tmp_path / "source"), "-o",
                 str(tmp_path / "out")]) == 2
    line = _one_line(capsys, "dataset import kth")
    assert re.search(message, line), line


# --- Model bundles ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def bundle(small_model, tmp_path_factory):
    """The small model's file, its header and its arrays."""
    path = save_handover_model(tmp_path_factory.mktemp("bundle") / "model.npz", small_model)
    with np.load(path, allow_pickle=False) as archive:
        arrays = {name: np.array(archive[name]) for name in archive.files}
    header = json.loads(str(arrays.pop(HEADER_KEY)[()]))
    return path, header, arrays


def _write(path, header, arrays):
    header = json.loads(json.dumps(header))
    header["arrays"] = {name: {"shape": list(np.shape(a)), "dtype": np.asarray(a).dtype.str}
                        for name, a in arrays.items()}
    with open(path, "wb") as stream:
        np.savez(stream, **{HEADER_KEY: np.array(json.dumps(header))}, **arrays)
    return path


def _edited(header, table, key, value):
    header = json.loads(json.dumps(header))
    header[table][key] = value
    return header


def _array(arrays, name, edit):
    value = np.array(arrays[name])
    edit(value)
    return {**arrays, name: value}


def _spd_broken(c):
    c[0] = -c[0]


def _nan(c):
    c.flat[0] = np.nan


def _asymmetric(c):
    c[0, 0, 1] += 0.1


def _priors(p):
    p[0] += 0.2


def _unstable(a):
    a[0] = -a[0]


def _indefinite(a):
    # Symmetric part with a positive eigenvalue, trace still negative.
    a[0] = a[0] + 100.0 * np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


MODELS = [
    ("format_version 2", lambda h, a: ({**h, "format_version": 2}, a),
     r"unsupported format_version 2 \(this version reads 1\)"),
    ("format_version '1'", lambda h, a: ({**h, "format_version": "1"}, a),
     r"unsupported format_version '1'"),
    ("kind gmm", lambda h, a: ({**h, "kind": "gmm"}, a),
     r"kind 'gmm' is not one of \['handover-model'\]"),
    ("no kind", lambda h, a: ({k: v for k, v in h.items() if k != "kind"}, a),
     r"kind None is not one of"),
    ("missing array", lambda h, a: (h, {k: v for k, v in a.items() if k != "follower/A"}),
     r"array 'follower/A' is missing"),
    ("NaN covariance", lambda h, a: (h, _array(a, "leader_handover/covariances", _nan)),
     r"array 'leader_handover/covariances' has non-finite values"),
    ("non-SPD covariance", lambda h, a: (h, _array(a, "leader_place/covariances", _spd_broken)),
     r"invalid SEDS model 'leader_place': covariances\[0\] is not positive definite"),
    ("asymmetric covariance", lambda h, a: (h, _array(a, "coupling/covariances", _asymmetric)),
     r"invalid GMM 'coupling': covariances must be symmetric"),
    ("priors sum to 1.2", lambda h, a: (h, _array(a, "coupling/priors", _priors)),
     r"invalid GMM 'coupling': priors must be positive and sum to 1, got sum 1.2"),
    ("A_k + A_k^T positive", lambda h, a: (h, _array(a, "follower/A", _unstable)),
     r"invalid SEDS model 'follower': unstable SEDS parameters: largest eigenvalue of "
     r"A_k \+ A_k\^T is [\d.]+ \(must be < 0\)"),
    ("A_k + A_k^T indefinite", lambda h, a: (h, _array(a, "leader_place/A", _indefinite)),
     r"invalid SEDS model 'leader_place': unstable SEDS parameters"),
    ("unknown setting", lambda h, a: (_edited(h, "kalman", "zzz", 1), a),
     r"unknown setting 'zzz' in the header's 'kalman' table"),
    ("provenance not a table", lambda h, a: ({**h, "provenance": [1]}, a),
     r"the header's 'provenance' is not a table"),
    ("nested coupling indices", lambda h, a: (_edited(h, "coupling", "in_idx", [[0], [1]]), a),
     r"in_idx: expected a flat list of indices, got shape \(2, 1\)"),
    ("coupling index out of range", lambda h, a: (_edited(h, "coupling", "in_idx", [0, 9]), a),
     r"in_idx: expected unique indices in \[0, 4\)"),
]


@pytest.mark.parametrize("case, edit, message", MODELS, ids=[c[0] for c in MODELS])
def test_a_bad_model_bundle_is_refused_naming_what_is_wrong(bundle, tmp_path, capsys, case,
                                                            edit, message):
    _, header, arrays = bundle
    path = _write(tmp_path / "bad.npz", *edit(header, arrays))
    with pytest.raises(ModelFileError, match=message):
        load_handover_model(path)
    assert main(["export-cds", str(path), "-o", str(tmp_path / "out")]) == 2
    assert f"{path}: " in _one_line(capsys, "export-cds")
    assert not (tmp_path / "out").exists()


class _Payload:
    """Unpickling it would create a file: a model file must never get that far."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def _raw_files(bundle, tmp_path):
    good = bundle[0].read_bytes()
    marker = tmp_path / "unpickled"
    files = {
        "pickle.npz": pickle.dumps(_Payload(marker)),
        "protocol0.npz": pickle.dumps({"a": 1}, protocol=0),
        "random.npz": np.random.default_rng(3).bytes(4096),
        "zeros.npz": bytes(256),
        "empty.npz": b"",
        "truncated-half.npz": good[:len(good) // 2],
        "truncated-end.npz": good[:-10],
        "zip-magic-only.npz": b"PK\x03\x04" + bytes(40),
        "text.npz": b"not a model",
    }
    paths = {}
    for name, data in files.items():
        paths[name] = tmp_path / name
        paths[name].write_bytes(data)
    return paths, marker


RAW = {
    "pickle.npz": r"a Python pickle, refused unread",
    "protocol0.npz": r"unrecognised content \(begins with 28 64 70 30",
    "random.npz": r"unrecognised content \(begins with [0-9a-f ]+; an .npz is a zip archive\)",
    "zeros.npz": r"unrecognised content \(begins with 00 00 00 00",
    "empty.npz": r"the file is empty",
    "truncated-half.npz": r"a damaged or truncated archive",
    "truncated-end.npz": r"a damaged or truncated archive",
    "zip-magic-only.npz": r"a damaged or truncated archive",
    "text.npz": r"unrecognised content",
}


def test_raw_bytes_pickles_and_truncations_are_refused_and_nothing_runs(bundle, tmp_path,
                                                                        capsys):
    paths, marker = _raw_files(bundle, tmp_path)
    for name, path in paths.items():
        with pytest.raises(ModelFileError, match=f"{name}: not a model file .*{RAW[name]}"):
            load_handover_model(path)
        # Random bytes are not "pickled data": numpy's word for anything it cannot read.
        assert main(["export-cds", str(path), "-o", str(tmp_path / "out")]) == 2
        line = _one_line(capsys, "export-cds")
        assert "pickled" not in line and f"{path}: not a model file" in line
    assert not marker.exists()


def test_an_object_array_inside_a_valid_archive_is_never_unpickled(bundle, tmp_path):
    _, header, arrays = bundle
    marker = tmp_path / "unpickled"
    path = tmp_path / "evil.npz"
    header = json.loads(json.dumps(header))
    header["arrays"]["evil"] = {"shape": [1]}
    with open(path, "wb") as stream:
        np.savez(stream, **{HEADER_KEY: np.array(json.dumps(header))}, **arrays,
                 evil=np.array([_Payload(marker)], dtype=object))
    with pytest.raises(ModelFileError, match="unreadable entry"):
        load_handover_model(path)
    assert not marker.exists()


def test_a_model_path_that_is_a_folder_is_named(tmp_path, capsys):
    (tmp_path / "m.npz").mkdir()
    assert main(["export-cds", str(tmp_path / "m.npz"), "-o", str(tmp_path / "out")]) == 2
    assert "m.npz: is a folder, not a model file" in _one_line(capsys, "export-cds")
