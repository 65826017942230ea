"""Import OptiTrack Motive CSV exports (format 1.2x), one file per trial.

The layout Motive writes (OptiTrack documentation, "Data Export: CSV")::

    Format Version,1.23,Take Name,...,Export Frame Rate,120.000000,...,Length Units,Meters,...
    <blank>
    ,Type,Rigid Body,Rigid Body,...,Marker,Marker,Marker
    ,Name,wristL,wristL,...,Unlabeled 1000,Unlabeled 1000,Unlabeled 1000
    ,ID,1,1,...,...
    ,Parent,...                                      (some versions; optional)
    ,,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Mean Marker Error,...
    Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,,...
    0,0.000000,...

An empty cell is an occlusion (kept as NaN). Rigid bodies, bones and markers are selected by
their ``Name`` (a rigid body wins over a marker of the same name); only their ``Position``
X, Y, Z columns are used. Lengths are converted from the declared ``Length Units``; Motive's
Y-up frame becomes our z-up frame by ``(x, y, z) -> (x, -z, y)`` (a proper rotation), and then,
when a follower is given, a rotation about z makes +y point from the leader toward the follower
(their mean horizontal offset over all imported files). Both rotations are recorded in
``dataset.json``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dynamics.errors import DataError
from intent.demonstrations import MIN_DEMONSTRATION_SPAN_M, track_span_m
from sim.data.importers.frames import check_subject, frame_metadata, yaw_alignment
from sim.data.recordings import (
    MILLIMETRE_SUSPICION_M,
    Trial,
    centimetre_suspect,
    check_row_width,
    check_trial,
    frame_aligned,
    parse_number,
    read_csv_rows,
    read_dataset,
    trial_id_from,
    write_dataset,
)

__all__ = ["LENGTH_UNITS", "UP_AXES", "MotiveTake", "read_motive", "default_name", "import_motive"]

#: Metres per declared ``Length Units``.
LENGTH_UNITS = {"Meters": 1.0, "Centimeters": 0.01, "Millimeters": 0.001}
#: Rotations from an export's frame to a z-up frame, by the export's up axis.
UP_AXES = {
    "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    "z": np.eye(3),
}
TYPE_PREFERENCE = ("Rigid Body", "Bone", "Marker", "Rigid Body Marker", "Bone Marker")
TIME_COLUMNS = ("Time (Seconds)", "Time")
#: Where an export declares its frame rate (Hz), the first one present.
RATE_KEYS = ("Export Frame Rate", "Capture Frame Rate")
MAX_HEADER_ROWS = 12
#: How ``dataset.json`` names the frame of a Motive import (then its up axis).
MOTIVE_SOURCE_FRAME = "OptiTrack Motive export"
#: Decimals of the times written (s): those of Motive's ``Time (Seconds)`` column.
MOTIVE_TIME_DECIMALS = 6
#: Motive runs on Windows: an export is UTF-8 (with a byte-order mark) or, from older versions
#: and some locales, the Windows-1252 code page (take and asset names with accents).
MOTIVE_ENCODINGS = ("utf-8-sig", "cp1252")


@dataclass(frozen=True, eq=False)
class MotiveTake:
    """The selected tracks of one Motive export, in metres, still in the export's axes.

    Parameters
    ----------
    path : Path
    metadata : dict
        The first row's key/value pairs.
    t : ndarray, shape (n_steps,)
        Seconds.
    leader : ndarray, shape (n_steps, 3)
        Metres, NaN where occluded.
    follower : ndarray, shape (n_steps, 3) or None
    lines : ndarray, shape (n_steps,)
        The line of each frame in the export (for messages).
    rate_hz : float or None
        The declared ``Export Frame Rate`` (else ``Capture Frame Rate``), frames per second;
        None when the export declares neither.
    """

    path: Path
    metadata: dict
    t: np.ndarray
    leader: np.ndarray
    follower: np.ndarray | None
    lines: np.ndarray
    rate_hz: float | None = None


def _metadata(row: list[str], path: Path) -> dict:
    first = row[0].strip() if row else ""
    if first.startswith(("Format Version;", "Format Version\t")):
        # Saved again by a spreadsheet of another locale: the whole row is one cell.
        name = "semicolons" if first[len("Format Version")] == ";" else "tabs"
        raise DataError(f"separated by {name}, not commas as Motive exports are: export the "
                        "take from Motive again, or save it comma-separated", path, 1,
                        "Format Version")
    if first != "Format Version":
        raise DataError("not a Motive CSV export: the first row should start with "
                        "'Format Version'", path, 1, first or None)
    cells = [cell.strip() for cell in row]
    return {cells[i]: cells[i + 1] for i in range(0, len(cells) - 1, 2) if cells[i]}


def _frame_rate(metadata: dict, path: Path) -> float | None:
    """The export's declared frame rate (Hz), None when it declares none."""
    key = next((key for key in RATE_KEYS if key in metadata), None)
    if key is None:
        return None
    rate = parse_number(metadata[key], path, 1, key)
    if not rate > 0:
        raise DataError(f"frame rate {metadata[key]!r}: expected a positive number of frames "
                        "per second", path, 1, key)
    return rate


def _header(rows: list[list[str]], path: Path) -> tuple[int, dict[str, list[str]]]:
    frame_line = next((index for index, row in enumerate(rows[:MAX_HEADER_ROWS])
                       if row and row[0].strip() == "Frame"), None)
    if frame_line is None:
        raise DataError(f"no 'Frame,Time,...' header row in the first {MAX_HEADER_ROWS} lines",
                        path, field="Frame")
    labelled = {row[1].strip(): row for row in rows[1:frame_line] if len(row) > 1}
    for label in ("Type", "Name"):
        if label not in labelled:
            raise DataError(f"missing the '{label}' header row", path, frame_line + 1, label)
    header = {"type": labelled["Type"], "name": labelled["Name"],
              "component": rows[frame_line - 1], "axis": rows[frame_line]}
    width = len(header["axis"])
    return frame_line, {key: [cell.strip() for cell in row] + [""] * (width - len(row))
                        for key, row in header.items()}


def _position_columns(header: dict[str, list[str]], name: str, path: Path, name_line: int
                      ) -> tuple[list[int], str]:
    found: dict[str, dict[str, int]] = {}
    for column, (kind, who, component, axis) in enumerate(zip(
            header["type"], header["name"], header["component"], header["axis"], strict=False)):
        if who == name and component == "Position" and axis in ("X", "Y", "Z"):
            found.setdefault(kind, {})[axis] = column
    complete = {kind: axes for kind, axes in found.items() if len(axes) == 3}
    if not complete:
        available = sorted({f"{who} ({kind})" for kind, who, component in zip(
            header["type"], header["name"], header["component"], strict=False)
            if component == "Position" and who})
        raise DataError(f"no rigid body or marker named {name!r} with X, Y, Z positions; the "
                        f"export has: {', '.join(available) or 'none'}", path, name_line, name)
    kind = min(complete, key=lambda k: TYPE_PREFERENCE.index(k) if k in TYPE_PREFERENCE
               else len(TYPE_PREFERENCE))
    return [complete[kind][axis] for axis in ("X", "Y", "Z")], kind


def read_motive(path: Path | str, leader: str, follower: str | None = None) -> MotiveTake:
    """Read one Motive CSV export and select the leader's (and follower's) positions.

    Parameters
    ----------
    path : path-like
    leader, follower : str
        ``Name`` of the rigid body, bone or marker; ``follower`` optional.

    Returns
    -------
    MotiveTake
        Positions converted to metres from the declared ``Length Units``.

    Raises
    ------
    DataError
        Not a Motive export, unknown length units, a frame rate that is not a positive
        number, missing header rows or time column, a name not in the export (the message
        lists the names that are), short rows, non-numeric cells, empty or non-increasing
        times, no samples, a leader or follower missing in every frame, a leader that
        moves less than :data:`~intent.demonstrations.MIN_DEMONSTRATION_SPAN_M` (lengths not
        as declared).
    """
    path = Path(path)
    rows = read_csv_rows(path, MOTIVE_ENCODINGS)
    metadata = _metadata(rows[0] if rows else [], path)
    units = metadata.get("Length Units", "Meters")
    if units not in LENGTH_UNITS:
        raise DataError(f"unknown length units {units!r}; expected one of "
                        f"{', '.join(LENGTH_UNITS)}", path, 1, "Length Units")
    rate = _frame_rate(metadata, path)
    frame_line, header = _header(rows, path)
    time_column = next((header["axis"].index(name) for name in TIME_COLUMNS
                        if name in header["axis"]), None)
    if time_column is None:
        raise DataError("no 'Time (Seconds)' column", path, frame_line + 1, "Time (Seconds)")
    name_line = 1 + next(index for index, row in enumerate(rows[:frame_line])
                         if len(row) > 1 and row[1].strip() == "Name")
    selected = {"leader": _position_columns(header, leader, path, name_line)[0]}
    if follower is not None:
        selected["follower"] = _position_columns(header, follower, path, name_line)[0]
    names = {"leader": leader, "follower": follower}
    times, tracks, lines = [], {who: [] for who in selected}, []
    for line, row in enumerate(rows[frame_line + 1:], start=frame_line + 2):
        if not row or all(not cell.strip() for cell in row):
            continue
        check_row_width(row, header["axis"], path, line, needed=0, trailing_empty=True)
        needed = max(time_column, *(max(columns) for columns in selected.values()))
        row = row + [""] * (needed + 1 - len(row))
        times.append(parse_number(row[time_column], path, line, header["axis"][time_column],
                                  allow_missing=False))
        for who, columns in selected.items():
            tracks[who].append([parse_number(row[column], path, line, f"{names[who]}:{axis}")
                                for axis, column in zip("XYZ", columns, strict=True)])
        lines.append(line)
    if not times:
        raise DataError("no frames after the header", path, frame_line + 2)
    _check_complete(path, metadata, rows, len(header["axis"]), len(times), lines[-1],
                    header["axis"])
    t = np.array(times)
    steps = np.diff(t)
    if np.any(steps <= 0):
        first = int(np.flatnonzero(steps <= 0)[0])
        raise DataError(f"time {t[first + 1]:g} on line {lines[first + 1]} does not increase "
                        f"from {t[first]:g} on line {lines[first]}", path, lines[first + 1],
                        header["axis"][time_column])
    scale = LENGTH_UNITS[units]
    positions = {who: np.array(values) * scale for who, values in tracks.items()}
    for who, values in positions.items():
        # A track never seen would import as a trial every reader refuses (no leader sample).
        if np.isnan(values).all():
            raise DataError(f"no sample of {names[who]!r} ({who}): missing in every frame",
                            path, frame_line + 2, names[who])
    _check_leader_moves(positions["leader"], metadata, units, path, leader)
    for who, values in positions.items():
        largest = np.nanmax(np.abs(values)) if not np.all(np.isnan(values)) else 0.0
        if largest > MILLIMETRE_SUSPICION_M:
            raise DataError(f"positions up to {largest:g} m look like millimetres or "
                            f"centimetres but the export {_declared(metadata, units)}: "
                            "re-export in metres, or fix 'Length Units'", path, 1, names[who])
        # Read back, a trial whose wrist ranges over tens of metres is refused as centimetres:
        # refused here, at the import, with the export's declaration.
        suspect = centimetre_suspect(values)
        if suspect is not None:
            col, row, span = suspect
            raise DataError(f"{names[who]} ranges over {span:.3g} m within the take: "
                            f"centimetres? the export {_declared(metadata, units)}: re-export "
                            "in metres, or fix 'Length Units'", path, lines[row],
                            f"{names[who]}:{'XYZ'[col]}")
    return MotiveTake(path, metadata, t, positions["leader"], positions.get("follower"),
                      np.array(lines), rate)


def _check_leader_moves(leader: np.ndarray, metadata: dict, units: str, path: Path,
                        name: str) -> None:
    """Refuse a take whose leader wrist ``(n_steps, 3)`` (m, NaN where occluded) spans less
    than a demonstration's least (:func:`intent.demonstrations.track_span_m`): a handover or a
    placement is a reach of tens of centimetres, so a few millimetres means the lengths are
    not what the export declares (metres declared as millimetres), or the track is not the
    moving wrist."""
    span = track_span_m(leader)
    if span is not None and span < MIN_DEMONSTRATION_SPAN_M:
        raise DataError(f"{name} (leader) moves {1e3 * span:.3g} mm over the whole take, a "
                        f"reach is tens of centimetres; the export {_declared(metadata, units)}"
                        " (lengths in metres declared smaller?), or this is not the moving "
                        "wrist", path, 1, name)


def _declared(metadata: dict, units: str) -> str:
    """What an export says of its lengths, for messages."""
    return (f"declares Length Units {units!r}" if "Length Units" in metadata
            else "declares no Length Units")


def _check_complete(path: Path, metadata: dict, rows: list[list[str]], width: int,
                    n_frames: int, last_line: int, axis: list[str]) -> None:
    """Refuse an export cut short: fewer frames than its ``Total Exported Frames``, or a last
    row with fewer cells than the header and no line end (a copy or a recording that stopped
    mid-line; a short row elsewhere is Motive leaving out trailing occluded cells)."""
    declared = metadata.get("Total Exported Frames", "")
    if declared.isdigit() and n_frames < int(declared):
        raise DataError(f"cut short: {n_frames} frames, the export declares {declared} "
                        "(Total Exported Frames)", path, last_line + 1)
    last = rows[-1]
    if len(last) < width:
        with path.open("rb") as stream:
            stream.seek(-1, 2)
            ends_a_line = stream.read(1) in (b"\n", b"\r")
        if not ends_a_line:
            raise DataError(f"cut short: the last frame has {len(last)} cells, the header "
                            f"{width}", path, last_line, axis[len(last)] or None)


def _trial_id(path: Path) -> str:
    return trial_id_from(path.stem, "take")


def _trial_ids(paths: Sequence[Path], names: Sequence[str], taken) -> list[str]:
    """Each take's trial id: its file name (``take1``), or its qualified name's parts joined
    (``P01_take1``, ``P01_day2_take1``; ``names`` as :func:`import_motive`'s) where another
    take of the import, or a trial id in ``taken`` (the dataset appended to), has that name:
    the folder-per-participant layout, ``P01/take1.csv`` beside ``P02/take1.csv``."""
    counts = Counter(_trial_id(path) for path in paths)
    ids = []
    for path, qualified in zip(paths, names, strict=True):
        name = _trial_id(path)
        if counts[name] > 1 or name in taken:
            name = trial_id_from(str(Path(qualified).with_suffix("")).replace("/", "_"),
                                 "take")
        ids.append(name)
    return ids


def default_name(path: Path | str) -> str:
    """A take's qualified name when given on its own: its folder's name and its file's
    (``P01/take1.csv``)."""
    path = Path(path).resolve()
    return f"{path.parent.name}/{path.name}"


def _locate(take: MotiveTake, leader: str, follower: str | None):
    """:func:`sim.data.recordings.check_trial`'s ``locate`` for a take's trial: the export
    and the frame's line; the field is the time column or the track's name."""
    def locate(row: int, column: str) -> tuple[Path, int, str]:
        field = (TIME_COLUMNS[0] if column == "t" else
                 follower if column.startswith("follower") else leader)
        return take.path, int(take.lines[row]), field
    return locate


def _same_recording(take: MotiveTake, trial: Trial, source2dataset) -> bool:
    """Whether ``take`` is ``trial`` imported again: the same times and leader track, in the
    dataset's frame, to the precision its trial files keep (1 us, 10 um)."""
    return (take.t.shape == trial.t.shape and np.allclose(take.t, trial.t, rtol=0, atol=1e-6)
            and np.allclose(take.leader @ source2dataset.T, trial.leader, rtol=0, atol=1e-5,
                            equal_nan=True))


def import_motive(files: Sequence[Path | str], out: Path | str, leader: str,
                  follower: str | None, label: str, subject: str | None = None,
                  align: bool = True, up_axis: str = "y", append: bool = False,
                  on_file: Callable[[str], None] | None = None,
                  names: Sequence[str] | None = None) -> Path:
    """Convert Motive exports (one trial each, all with ``label``) into the trial layout.

    Parameters
    ----------
    files : sequence of path-like
        Motive CSV exports.
    out : path-like
        Output dataset folder.
    leader, follower : str
        Names of the leader's and (optional) follower's rigid body or marker.
    label : {"handover", "place"}
    subject : str, optional
        Subject of every trial; default the first part of each file's qualified name
        (``names``).
    align : bool
        Rotate about z so that +y points from the leader toward the follower (needs a
        follower, or an existing dataset's rotation when appending).
    up_axis : {"y", "z"}
        The export's up axis: ``"y"`` for Motive's default, ``"z"`` for a Z-up axis convention.
    append : bool
        Add to the dataset already in ``out`` (same rotation as recorded there) instead of
        replacing it.
    on_file : callable, optional
        Called with each trial id once read.
    names : sequence of str, optional
        Each file's qualified name, ``/``-separated: the folder it was found in and its path
        under it (``P01/take1.csv``, or ``P01/day2/take1.csv`` for a file under ``P01`` found
        in the folder given). Its first part is the file's default subject, and its parts
        joined are the trial id where the file's name is taken. Default
        :func:`default_name` (the file's folder and its name).

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    DataError
        Any error of :func:`read_motive`, an invalid ``subject`` (before any file is read),
        no file, an unknown up axis or label, a duplicate trial id, alignment without a
        follower, a follower that is the leader, appending with another up axis than the
        dataset's (or to a dataset not imported from Motive), or a trial that
        :func:`sim.data.recordings.check_trial` refuses (what every reader of the written
        dataset would refuse, times colliding at the microseconds written included), naming
        the export and its line.
    """
    check_subject(subject)
    if up_axis not in UP_AXES:
        raise DataError(f"unknown up axis {up_axis!r}; expected y or z", field="up")
    if not files:
        raise DataError("no Motive CSV file to import")
    if follower is not None and follower == leader:
        raise DataError(f"the leader and the follower are the same track {leader!r}",
                        field="follower")
    out = Path(out)
    # The dataset appended to is checked before any file is read.
    existing = read_dataset(out) if append and (out / "manifest.csv").is_file() else None
    to_zup = UP_AXES[up_axis]
    source_frame = f"{MOTIVE_SOURCE_FRAME} ({up_axis.upper()} up)"
    recorded = existing.metadata.get("frame", {}).get("source_frame") if existing else None
    if existing is not None and not str(recorded).startswith(MOTIVE_SOURCE_FRAME):
        # No Motive frame to reuse: this import's own alignment would mix two frames.
        raise DataError("the dataset in the output folder was not imported from Motive: "
                        "--append adds to a Motive import only (--overwrite replaces it)",
                        out / "dataset.json", field="frame")
    if existing is not None and recorded != source_frame:
        # Its rotation turns exports of that frame, not of this one, into the dataset's.
        raise DataError(f"the dataset was imported from {recorded!r}, these files are read as "
                        f"{source_frame!r}: append them with the same --up",
                        out / "dataset.json", field="frame")
    trials = [] if existing is None else list(existing.trials)
    names = [default_name(path) for path in files] if names is None else list(names)
    ids = _trial_ids([Path(path) for path in files], names,
                     {trial.trial_id for trial in trials})
    takes = []
    for path, trial_id in zip(files, ids, strict=True):
        takes.append(read_motive(path, leader, follower))
        if on_file is not None:
            on_file(trial_id)
    rotation, estimated = np.eye(3), "not aligned: the export's horizontal axes are kept"
    aligned = False
    if existing is not None and "source2dataset" in existing.metadata.get("frame", {}):
        rotation = np.array(existing.metadata["frame"]["source2dataset"]) @ to_zup.T
        estimated = existing.metadata["frame"]["estimated_from"]
        aligned = frame_aligned(existing.metadata)
    elif align:
        if follower is None:
            raise DataError("aligning +y from the leader to the follower needs --follower "
                            "(or pass --no-align)", field="follower")
        offsets = np.array([np.nanmean(take.follower - take.leader, axis=0) @ to_zup.T
                            for take in takes])
        rotation = yaw_alignment(offsets, [take.path.name for take in takes])
        aligned = True
        estimated = ("mean horizontal leader-to-follower offset over "
                     f"{len(takes)} Motive file(s)")
    source2dataset = rotation @ to_zup
    for take in takes:
        again = next((trial for trial in trials if _same_recording(take, trial, source2dataset)),
                     None)
        if again is not None:
            raise DataError(f"already in the dataset in the output folder, as trial "
                            f"{again.trial_id!r}", take.path)
    # A trial id is the file's name, or its folder's and file's: say which file, or the
    # dataset, took it first.
    taken = {trial.trial_id: "the dataset in the output folder" for trial in trials}
    for take, trial_id, qualified in zip(takes, ids, names, strict=True):
        if trial_id in taken:
            raise DataError(f"its trial id {trial_id!r} is already taken by {taken[trial_id]}",
                            take.path, field="trial_id")
        taken[trial_id] = str(take.path)
        name = subject if subject is not None else qualified.split("/")[0].strip() or "subject"
        trial = Trial(trial_id, label, name, take.t, take.leader @ source2dataset.T,
                      None if take.follower is None else take.follower @ source2dataset.T)
        try:
            check_trial(trial, _locate(take, leader, follower), MOTIVE_TIME_DECIMALS)
        except DataError as error:
            if error.field == TIME_COLUMNS[0] or "leader sample" in error.reason:
                raise
            # A length the reader refuses: say what the export declared.
            units = take.metadata.get("Length Units", "Meters")
            raise DataError(f"{error.reason} (the export {_declared(take.metadata, units)})",
                            error.path, error.line, error.field) from None
        trials.append(trial)
    # One rate for the dataset only when every file (and the dataset appended to) agrees.
    rates = {take.rate_hz for take in takes}
    if existing is not None:
        rates.add(existing.metadata.get("rate_hz"))
    metadata = dict(existing.metadata) if existing is not None else {}
    metadata.pop("rate_hz", None)
    metadata.update({
        "frame": frame_metadata(source2dataset, source_frame, estimated, aligned),
        "source": "OptiTrack Motive CSV export, format version "
                  f"{takes[0].metadata.get('Format Version', '?')}",
        "mapping": {"leader": leader, "follower": follower},
        "importer": "resonance dataset import motive",
    })
    if len(rates) == 1 and None not in rates:
        metadata["rate_hz"] = rates.pop()
    # Motive writes its times to the microsecond; the layout's default 0.1 ms would round a
    # 360 Hz sample interval (2.78 ms) by up to 1.8 %, alternately up and down.
    return write_dataset(out, trials, metadata, time_decimals=MOTIVE_TIME_DECIMALS)
