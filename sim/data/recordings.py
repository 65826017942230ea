"""Recordings in the trial layout: typed, frozen records and their CSV/JSON files.

The layout (specified in ``datasets/README.md``)::

    DATASET/manifest.csv            trial_id,label,subject,file      label: handover | place
    DATASET/trials/<trial_id>.csv   t,leader_x,leader_y,leader_z,follower_x,follower_y,follower_z
    DATASET/dataset.json            optional: units, rate_hz, frame, source, licence, ...

``t`` is in seconds on the recording's own clock (strictly increasing, any offset, not necessarily
uniform); positions are in metres, z up, +y from the leader toward the follower. An empty cell or
``nan`` is a missing sample and is kept as NaN: nothing is dropped or interpolated at load time.
The follower columns may be absent or all empty (human-robot recordings). Extra columns and
files are ignored, except columns named ``leader_*`` / ``follower_*`` that are not ours, which
are almost always typos and are refused. Every other malformed input raises
:class:`dynamics.errors.DataError` naming the file, the line and the field.
"""

from __future__ import annotations

import array
import csv
import hashlib
import io
import json
import math
import re
import types
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dynamics.errors import DataError
from sim.data.staging import StagedWrites

__all__ = [
    "LABELS",
    "MILLIMETRE_SUSPICION_M",
    "CENTIMETRE_SUSPICION_M",
    "centimetre_suspect",
    "MILLISECOND_SUSPICION_S",
    "SPEED_SUSPICION_M_S",
    "TRIAL_COLUMNS",
    "trial_id_from",
    "Trial",
    "Dataset",
    "MAX_LINE_CHARS",
    "read_text",
    "iter_csv_rows",
    "read_csv_rows",
    "check_row_width",
    "delimiter_hint",
    "parse_number",
    "check_trial",
    "read_trial",
    "read_dataset",
    "write_dataset",
    "dataset_hash",
    "select_subjects",
    "split_by_subject",
    "frame_aligned",
    "frame_warning",
]

#: The action labels a trial may carry.
LABELS = ("handover", "place")
#: Columns of a trial file, in the order they are written.
TRIAL_COLUMNS = ("t", "leader_x", "leader_y", "leader_z", "follower_x", "follower_y", "follower_z")
MANIFEST_COLUMNS = ("trial_id", "label", "subject", "file")
LEADER_COLUMNS = TRIAL_COLUMNS[1:4]
FOLLOWER_COLUMNS = TRIAL_COLUMNS[4:7]
#: A position coordinate beyond this many metres from the capture origin is taken as millimetres.
MILLIMETRE_SUSPICION_M = 50.0
#: The farthest coordinate (m) a capture in centimetres is taken to reach, for the hint.
MAX_CENTIMETRE_READING_M = 5.0
#: A wrist coordinate whose 1st-99th percentile range in one trial exceeds this many metres is
#: taken as centimetres (a handover's wrist, walking up included, stays within a few metres).
CENTIMETRE_SUSPICION_M = 10.0
#: A median sample interval above this many seconds is taken as times in milliseconds (motion
#: capture samples at 30 Hz or faster).
MILLISECOND_SUSPICION_S = 1.0
#: A wrist faster than this (m/s) is taken as lengths 10 times too large: the fastest wrist of
#: the shipped recordings (synthetic and KTH) peaks at 1.6 m/s, a seated reach at 0.5-1.5 m/s,
#: and the same reaches in decimetres (millimetres exported as centimetres) at 5-10 m/s.
SPEED_SUSPICION_M_S = 4.0
#: ... for at least this long (s): a marker swap or a ghost marker the cleaning leaves (it
#: replaces glitches of up to 5 samples) jumps for a sample or two, a reach 10 times too
#: large stays above the limit for hundreds of milliseconds.
SPEED_SUSTAINED_S = 0.1
TRIAL_ID_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def trial_id_from(name: str, fallback: str) -> str:
    """A trial id made of a lab's file or folder ``name`` (``"Übergabe (1)"`` ->
    ``"bergabe_1"``): each run of characters a trial id may not hold becomes ``_``, the ends
    trimmed; ``fallback`` when nothing is left."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_.-") or fallback
MISSING_CELLS = ("", "nan", "NaN", "NAN")


def _read_only(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=np.float64, copy=True)
    array.setflags(write=False)
    return array


def _frozen_mapping(mapping: Mapping | None) -> Mapping:
    # A JSON round trip deep-copies and proves the metadata can be written back.
    return types.MappingProxyType(json.loads(json.dumps(dict(mapping or {}))))


@dataclass(frozen=True, eq=False)
class Trial:
    """One demonstration: the leader's (and optionally the follower's) right wrist over time.

    Parameters
    ----------
    trial_id : str
        Unique within its dataset; also the trial's file name stem.
    label : {"handover", "place"}
        The leader's action.
    subject : str
        Who performed it (a dyad or a person); the unit of subject-wise splitting. Not empty,
        without surrounding spaces or control characters.
    t : ndarray, shape (n_steps,)
        Sample times (s), strictly increasing, finite.
    leader : ndarray, shape (n_steps, 3)
        Leader wrist positions (m); NaN where the sample is missing.
    follower : ndarray, shape (n_steps, 3), or None
        Follower wrist positions (m), NaN where missing; None when not recorded.
    source : str or None
        The file it was read from (for messages); None for a trial made in memory.
    """

    trial_id: str
    label: str
    subject: str
    t: np.ndarray
    leader: np.ndarray
    follower: np.ndarray | None = None
    source: str | None = None

    def __post_init__(self):
        if not TRIAL_ID_PATTERN.match(self.trial_id):
            raise DataError(f"invalid trial id {self.trial_id!r}: use letters, digits, _ . -",
                            field="trial_id")
        if self.label not in LABELS:
            raise DataError(f"unknown label {self.label!r}; expected one of {', '.join(LABELS)}",
                            field="label")
        if not self.subject:
            raise DataError(f"trial {self.trial_id}: empty subject", field="subject")
        # The manifest's cells are read stripped, and one row is one line: a subject that would
        # not read back as itself is refused.
        if self.subject != self.subject.strip() or not self.subject.isprintable():
            raise DataError(f"trial {self.trial_id}: subject {self.subject!r} has surrounding "
                            "spaces or control characters", field="subject")
        t = _read_only(self.t)
        if t.ndim != 1 or t.size == 0:
            raise DataError(f"trial {self.trial_id}: t must have shape (n_steps,) with "
                            f"n_steps >= 1, got {t.shape}", field="t")
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise DataError(f"trial {self.trial_id}: t must be finite and strictly increasing",
                            field="t")
        leader = _read_only(self.leader)
        if leader.shape != (t.size, 3):
            raise DataError(f"trial {self.trial_id}: leader must have shape ({t.size}, 3), got "
                            f"{leader.shape}", field="leader")
        follower = None if self.follower is None else _read_only(self.follower)
        if follower is not None and follower.shape != (t.size, 3):
            raise DataError(f"trial {self.trial_id}: follower must have shape ({t.size}, 3), "
                            f"got {follower.shape}", field="follower")
        for name, positions in (("leader", leader), ("follower", follower)):
            if positions is not None and np.any(np.isinf(positions)):
                raise DataError(f"trial {self.trial_id}: infinite {name} position", field=name)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "leader", leader)
        object.__setattr__(self, "follower", follower)

    @property
    def n_steps(self) -> int:
        """Number of samples."""
        return int(self.t.size)

    @property
    def where(self) -> str:
        """The trial's file, or ``trial <id>`` for one made in memory: what messages name."""
        return self.source if self.source is not None else f"trial {self.trial_id}"


@dataclass(frozen=True, eq=False)
class Dataset:
    """Trials plus the dataset-level metadata of ``dataset.json``.

    Parameters
    ----------
    trials : tuple of Trial
        In manifest order; trial ids unique.
    metadata : mapping
        The content of ``dataset.json`` (empty when there is none).
    root : Path or None
        The folder it was read from.
    """

    trials: tuple[Trial, ...]
    metadata: Mapping = field(default_factory=dict)
    root: Path | None = None

    def __post_init__(self):
        trials = tuple(self.trials)
        seen = set()
        for trial in trials:
            if trial.trial_id in seen:
                raise DataError(f"duplicate trial id {trial.trial_id!r}", field="trial_id")
            seen.add(trial.trial_id)
        object.__setattr__(self, "trials", trials)
        object.__setattr__(self, "metadata", _frozen_mapping(self.metadata))

    def __len__(self) -> int:
        return len(self.trials)

    def with_label(self, label: str) -> tuple[Trial, ...]:
        """The trials carrying ``label``."""
        return tuple(trial for trial in self.trials if trial.label == label)

    @property
    def subjects(self) -> tuple[str, ...]:
        """The distinct subjects, sorted."""
        return tuple(sorted({trial.subject for trial in self.trials}))


#: Longest line (characters) a CSV file of the trial layout may have: a trial row is under
#: 200; a longer line is not a row of samples (binary garbage, a file with no line ends), and
#: refusing it keeps the reader's memory bounded whatever the file holds.
MAX_LINE_CHARS = 1 << 20


class _UndecodableText(DataError):
    """A byte the encoding tried does not decode (:func:`read_csv_rows` tries the next)."""


def _decode_error(path: Path, encoding: str) -> DataError:
    """The error naming the first line of ``path`` that ``encoding`` does not decode (read
    again line by line, in binary, only once decoding has failed)."""
    decoder_name = "utf-8" if encoding == "utf-8-sig" else encoding
    with path.open("rb") as handle:
        for number, raw in enumerate(handle, start=1):
            try:
                raw.decode(decoder_name)
            except UnicodeDecodeError as error:
                return _UndecodableText(f"byte 0x{raw[error.start]:02x} is not {decoder_name} "
                                        "text (not a text file, or saved in another encoding)",
                                        path, number)
    return _UndecodableText(f"not {decoder_name} text (not a text file, or saved in another "
                            "encoding)", path)


def _text_encoding(encoding: str) -> str:
    # UTF-8 files saved by spreadsheet programs start with a byte-order mark: not a character
    # of the header.
    return "utf-8-sig" if encoding.lower().replace("_", "-") in ("utf-8", "utf8") else encoding


def read_text(path: Path | str, encodings: Sequence[str] = ("utf-8",)) -> str:
    """A text file decoded with the first of ``encodings`` that decodes all of it (a UTF-8
    byte-order mark is dropped).

    Raises
    ------
    DataError
        Naming the file and the line of the first byte that none of them decodes (the error of
        the last encoding tried).
    """
    path = Path(path)
    data = path.read_bytes()
    for encoding in encodings:
        try:
            return data.decode(_text_encoding(encoding))
        except UnicodeDecodeError as error:
            failure = error, encoding
    error, encoding = failure
    line = data.count(b"\n", 0, error.start) + 1
    raise DataError(f"byte 0x{data[error.start]:02x} is not {encoding} text (not a text file, "
                    f"or saved in another encoding)", path, line)


def iter_csv_rows(path: Path | str, encoding: str = "utf-8"):
    """Stream the rows of a CSV file: yields ``(line, row)``, ``line`` the physical line (from
    1) on which the row begins (where an unclosed quote opened), ``row`` a list of str.
    Memory stays bounded by the longest line whatever the file's size (a UTF-8 byte-order
    mark is dropped).

    Raises
    ------
    DataError
        A byte ``encoding`` does not decode (file and line), a line longer than
        :data:`MAX_LINE_CHARS`, or malformed CSV quoting (file and line).
    """
    path = Path(path)
    encoding = _text_encoding(encoding)
    with path.open("rb") as raw:
        text = io.TextIOWrapper(raw, encoding=encoding, newline="")
        count = 0

        def lines():
            nonlocal count
            while True:
                line = text.readline(MAX_LINE_CHARS + 1)
                if not line:
                    return
                count += 1
                if len(line) > MAX_LINE_CHARS:
                    raise DataError(f"a line longer than {MAX_LINE_CHARS} characters: not a "
                                    "CSV file of samples", path, count)
                yield line

        reader = csv.reader(lines())
        try:
            begins = 1
            for row in reader:
                yield begins, row
                begins = reader.line_num + 1
        except UnicodeDecodeError:
            raise _decode_error(path, encoding) from None
        except csv.Error as error:
            raise DataError(f"malformed CSV ({error})", path, max(count, 1)) from None


def read_csv_rows(path: Path | str, encodings: Sequence[str] = ("utf-8",)) -> list[list[str]]:
    """Every row of a CSV file, decoded with the first of ``encodings`` that decodes all of it
    (errors as :func:`iter_csv_rows`, the decoding error being the last encoding's)."""
    for k, encoding in enumerate(encodings):
        try:
            return [row for _, row in iter_csv_rows(path, encoding)]
        except _UndecodableText:
            if k + 1 == len(encodings):
                raise
    raise ValueError("read_csv_rows needs at least one encoding")


def check_row_width(row: Sequence[str], header: Sequence[str], path, line: int,
                    needed: int | None = None, trailing_empty: bool = False) -> None:
    """Refuse a data row whose cells do not line up with its ``header``: fewer than ``needed``
    (default: one per header column), or more than the header has. A stray or a missing
    delimiter shifts every later value into the wrong column, so neither is read. With
    ``trailing_empty``, extra cells that are all empty (a trailing delimiter, as some
    exporters write) are allowed.

    Raises
    ------
    DataError
        File and line; for a short row, the first column missing.
    """
    needed = len(header) if needed is None else needed
    if len(row) < needed:
        raise DataError(f"{len(row)} cells, the header has {len(header)}", path, line,
                        str(header[len(row)]).strip())
    extra = row[len(header):]
    if extra and not (trailing_empty and not any(cell.strip() for cell in extra)):
        raise DataError(f"{len(row)} cells, the header has {len(header)} (a stray delimiter "
                        "would shift the values after it into the wrong columns)", path, line)


def parse_number(cell: str, path, line: int, column: str, allow_missing: bool = True) -> float:
    """One numeric cell: a decimal number (``1.5``, ``-2e-3``), or NaN for a missing one
    (empty, ``nan``) where ``allow_missing``.

    Raises
    ------
    DataError
        File, line and column: not a number (Python's own spellings beyond plain decimals,
        such as ``1_000``, included), an infinite value, a missing value where none may be.
    """
    text = cell.strip()
    if text in MISSING_CELLS:
        if allow_missing:
            return math.nan
        raise DataError("missing value (times may not be empty)", path, line, column)
    try:
        if "_" in text:
            raise ValueError(text)
        value = float(text)
    except ValueError:
        raise DataError(f"not a number: {text!r}", path, line, column) from None
    if math.isinf(value):
        raise DataError(f"infinite value {text!r}", path, line, column)
    return value


def delimiter_hint(columns: Sequence[str], what: str = "the trial layout") -> str:
    """What to say when a header is one cell holding another delimiter (a semicolon- or
    tab-separated export): the layout is comma-separated."""
    if len(columns) == 1:
        for delimiter, name in ((";", "semicolons"), ("\t", "tabs"), ("|", "bars")):
            if delimiter in columns[0]:
                return f"; the file seems separated by {name}, {what} uses commas"
    return ""


def _check_header(header: list[str], path: Path) -> dict[str, int]:
    columns = [name.strip() for name in header]
    index: dict[str, int] = {}
    for position, name in enumerate(columns):
        if name in index:
            raise DataError(f"duplicate column {name!r}", path, 1, name)
        index[name] = position
    for name in columns:
        ours = name.startswith(("leader_", "follower_")) or name == "t"
        if ours and name not in TRIAL_COLUMNS:
            raise DataError(f"unknown column {name!r}; the trial columns are "
                            f"{','.join(TRIAL_COLUMNS)}", path, 1, name)
    for name in ("t", *LEADER_COLUMNS):
        if name not in index:
            raise DataError(f"missing column {name!r} (header: {','.join(columns)})"
                            f"{delimiter_hint(columns)}", path, 1, name)
    present = [name for name in FOLLOWER_COLUMNS if name in index]
    if present and len(present) != 3:
        missing = [name for name in FOLLOWER_COLUMNS if name not in index]
        raise DataError(f"missing column {missing[0]!r}: follower columns come as a triple",
                        path, 1, missing[0])
    return index


def _check_millimetres(positions: np.ndarray, columns: Sequence[str], locate) -> None:
    """Refuse a coordinate of ``positions`` ``(n_steps, n_columns)`` beyond
    :data:`MILLIMETRE_SUSPICION_M` (``locate`` as :func:`check_trial`'s)."""
    magnitude = np.where(np.isnan(positions), 0.0, np.abs(positions))
    if magnitude.size and magnitude.max() > MILLIMETRE_SUSPICION_M:
        row, col = np.unravel_index(np.argmax(magnitude), magnitude.shape)
        # Up to 5 m in centimetres (a wrist 90 cm above the floor) reads as well as millimetres.
        units = ("millimetres or centimetres", "divide by 1000 or 100") if (
            magnitude.max() <= 100 * MAX_CENTIMETRE_READING_M) else ("millimetres",
                                                                     "divide by 1000")
        raise DataError(f"position {positions[row, col]:g} looks like {units[0]}; the trial "
                        f"layout is in metres ({units[1]})", *locate(int(row), columns[col]))


def centimetre_suspect(positions: np.ndarray) -> tuple[int, int, float] | None:
    """The first coordinate of ``positions`` ``(n_steps, n_columns)`` (m, NaN where missing)
    that ranges over more than :data:`CENTIMETRE_SUSPICION_M` (1st to 99th percentile, so
    that a few stray samples do not count), as ``(column, row at its high end, span m)``;
    None if there is none."""
    valid = ~np.isnan(positions)
    for col in range(positions.shape[1]):
        values = positions[valid[:, col], col]
        if values.size < 2:
            continue
        low, high = np.percentile(values, [1.0, 99.0])
        if high - low > CENTIMETRE_SUSPICION_M:
            row = int(np.flatnonzero(valid[:, col] & (positions[:, col] >= high))[0])
            return col, row, float(high - low)
    return None


def _check_centimetres(positions: np.ndarray, columns: Sequence[str], locate) -> None:
    """Refuse a :func:`centimetre_suspect` wrist coordinate: ``positions`` ``(n_steps,
    n_columns)`` in the file's units, NaN where missing."""
    suspect = centimetre_suspect(positions)
    if suspect is not None:
        col, row, span = suspect
        raise DataError(f"{columns[col]} ranges over {span:.3g} m within the trial: "
                        "centimetres? the trial layout is in metres (divide by 100)",
                        *locate(row, columns[col]))


def _check_seconds(t: np.ndarray, locate) -> None:
    """Refuse times ``(n_steps,)`` whose median interval exceeds
    :data:`MILLISECOND_SUSPICION_S`, naming the second sample."""
    if t.size >= 2 and np.median(np.diff(t)) > MILLISECOND_SUSPICION_S:
        raise DataError(f"samples a median {np.median(np.diff(t)):g} s apart: milliseconds? "
                        "the trial layout's t is in seconds (divide by 1000)", *locate(1, "t"))


def _check_leader_samples(leader: np.ndarray, locate) -> None:
    """Refuse a leader ``(n_steps, 3)`` with fewer than two samples (rows without NaN): no
    motion to segment, evaluate or train on."""
    valid = ~np.isnan(leader).any(axis=1)
    if not valid.any():
        raise DataError("no leader sample: every leader cell is missing", *locate(0, "leader_x"))
    if valid.sum() < 2:
        raise DataError("one leader sample: a motion needs at least 2 (every command "
                        "segments the leader's motion)", *locate(int(np.argmax(valid)),
                                                                 "leader_x"))


def _check_speed(trial: Trial, locate) -> None:
    """Refuse a wrist faster than :data:`SPEED_SUSPICION_M_S` for :data:`SPEED_SUSTAINED_S`
    or longer (speed of the path cleaned as ``resonance dataset stats`` cleans it: gaps
    bridged, outliers replaced, lightly smoothed), naming the sample of the peak."""
    from sim.data.stats import clean_positions, speed

    for wrist in ("leader", "follower"):
        positions = getattr(trial, wrist)
        if positions is None or np.count_nonzero(~np.isnan(positions).any(axis=1)) < 2:
            continue
        speeds = speed(trial.t, clean_positions(trial.t, positions)[0])
        row = int(np.argmax(speeds))
        if _longest_above(trial.t, speeds, SPEED_SUSPICION_M_S) >= SPEED_SUSTAINED_S:
            raise DataError(f"the {wrist} wrist moves at {speeds[row]:.3g} m/s, a wrist "
                            f"handing over or placing stays under {SPEED_SUSPICION_M_S:g} m/s: "
                            "lengths 10 times too large? (decimetres, or millimetres exported as "
                            "centimetres; the trial layout is in metres)",
                            *locate(row, wrist))


def _longest_above(t: np.ndarray, values: np.ndarray, limit: float) -> float:
    """The longest time (s) over which ``values`` (one per time of ``t``) stay above
    ``limit``: from the first sample of a run above it to the first after it."""
    above = np.concatenate([[False], values > limit, [False]])
    starts = np.flatnonzero(~above[:-1] & above[1:])
    ends = np.flatnonzero(above[:-1] & ~above[1:])  # one past each run
    return max((float(t[min(end, t.size - 1)] - t[start]) for start, end
                in zip(starts, ends, strict=True)), default=0.0)


def check_trial(trial: Trial, locate, time_decimals: int | None = None) -> None:
    """Refuse a trial whose values no reader of the trial layout accepts: what
    :func:`read_trial` checks of every trial it reads, and what the importers check of every
    trial before writing it (so an import never writes what a reader refuses).

    Parameters
    ----------
    trial : Trial
        Times (s), positions (m).
    locate : callable
        ``locate(row, column) -> (path, line, field)``: where sample ``row`` (0-based) of
        ``column`` (a trial column such as ``"leader_z"``, ``"t"``, or a wrist, ``"leader"``)
        came from, for the error.
    time_decimals : int, optional
        The decimals the times will be written with: times that collide once rounded are
        refused (what :func:`write_dataset` would refuse, without a file to name).

    Raises
    ------
    DataError
        Millimetre- or centimetre-looking positions, millisecond-looking times, fewer than
        two leader samples, a wrist faster than :data:`SPEED_SUSPICION_M_S`, times that
        collide at ``time_decimals``.
    """
    blocks = [trial.leader] if trial.follower is None else [trial.leader, trial.follower]
    columns = TRIAL_COLUMNS[1:1 + 3 * len(blocks)]
    positions = np.hstack(blocks)
    _check_millimetres(positions, columns, locate)
    _check_centimetres(positions, columns, locate)
    _check_seconds(trial.t, locate)
    if time_decimals is not None:
        collide = np.flatnonzero(np.diff(np.round(trial.t, time_decimals)) <= 0)
        if collide.size:
            k = int(collide[0])
            raise DataError(f"times {trial.t[k]:.9g} and {trial.t[k + 1]:.9g} s collide at "
                            f"{time_decimals} decimals, as the trial layout keeps them",
                            *locate(k + 1, "t"))
    _check_leader_samples(trial.leader, locate)
    _check_speed(trial, locate)


def read_trial(path: Path | str, trial_id: str, label: str, subject: str) -> Trial:
    """Read one trial file.

    Parameters
    ----------
    path : path-like
        The trial CSV (header row, then one sample per line).
    trial_id, label, subject : str
        As listed in the manifest.

    Returns
    -------
    Trial
        With NaN wherever a position cell is empty or ``nan``; ``follower`` None when the
        follower columns are absent or entirely empty.

    Raises
    ------
    DataError
        Naming the file, line and field: missing/unknown/duplicate columns, short rows,
        non-numeric or infinite cells, empty times, non-increasing or duplicate timestamps,
        an empty trial, and what :func:`check_trial` refuses (millimetre- or
        centimetre-looking positions, millisecond-looking times, fewer than two leader
        samples, a wrist too fast for a person's).
    """
    path = Path(path)
    rows = iter_csv_rows(path)
    first = next(rows, None)
    if first is None:
        raise DataError("empty file: expected a header row", path, 1)
    header = first[1]
    index = _check_header(header, path)
    has_follower = FOLLOWER_COLUMNS[0] in index
    wanted = ("t", *LEADER_COLUMNS, *(FOLLOWER_COLUMNS if has_follower else ()))
    # Streamed into flat arrays of numbers: memory grows with the samples, not with the text.
    flat, line_numbers = array.array("d"), array.array("q")
    previous_t, previous_line = -math.inf, 0
    for line, row in rows:
        if not row or all(not cell.strip() for cell in row):
            continue
        check_row_width(row, header, path, line)
        values = [parse_number(row[index[name]], path, line, name, name != "t")
                  for name in wanted]
        if values[0] <= previous_t:
            kind = "duplicate" if values[0] == previous_t else "decreasing"
            raise DataError(f"{kind} timestamp: t={values[0]:g} on line {line} after "
                            f"t={previous_t:g} on line {previous_line}", path, line, "t")
        previous_t, previous_line = values[0], line
        flat.extend(values)
        line_numbers.append(line)
    if not line_numbers:
        raise DataError("empty trial: no samples after the header", path, 2)
    data = np.frombuffer(flat, dtype=np.float64).reshape(-1, len(wanted))
    lines = np.frombuffer(line_numbers, dtype=np.int64)
    follower = data[:, 4:7] if has_follower else None
    if follower is not None and np.all(np.isnan(follower)):
        follower = None
    trial = Trial(trial_id, label, subject, data[:, 0], data[:, 1:4], follower, str(path))
    check_trial(trial, lambda row, column: (path, int(lines[row]), column))
    return trial


#: How ``dataset.json`` may name the trial layout's unit (any case): a lab writing it out in
#: full was refused, "units 'metres': the trial layout is in metres" (found by a reviewer).
METRE_NAMES = ("m", "metre", "metres", "meter", "meters")


def _read_metadata(path: Path) -> dict:
    try:
        metadata = json.loads(read_text(path))
    except json.JSONDecodeError as error:
        raise DataError(f"invalid JSON: {error.msg}", path, error.lineno) from None
    if not isinstance(metadata, dict):
        raise DataError("expected a JSON object", path, 1)
    units = metadata.get("units", "m")
    if not (isinstance(units, str) and units.strip().lower() in METRE_NAMES):
        raise DataError(f"units {units!r}: the trial layout is in metres ('m')", path,
                        field="units")
    rate = metadata.get("rate_hz")
    if rate is not None and not (isinstance(rate, int | float) and not isinstance(rate, bool)
                                 and math.isfinite(rate) and rate > 0):
        raise DataError(f"rate_hz {rate!r}: expected a positive number of samples per second",
                        path, field="rate_hz")
    frame = metadata.get("frame")
    if frame is not None and not isinstance(frame, dict):
        raise DataError(f"frame {frame!r}: expected a JSON object (name, axes, aligned, ...)",
                        path, field="frame")
    # A string "false" would read as true: the frame taken for aligned, the warning lost.
    aligned = (frame or {}).get("aligned")
    if aligned is not None and not isinstance(aligned, bool):
        raise DataError(f"frame.aligned {aligned!r}: expected true or false (JSON booleans)",
                        path, field="frame.aligned")
    return metadata


def read_dataset(root: Path | str) -> Dataset:
    """Read a dataset folder in the trial layout.

    Parameters
    ----------
    root : path-like
        The folder holding ``manifest.csv``, ``trials/`` and optionally ``dataset.json``.

    Returns
    -------
    Dataset
        Trials in manifest order.

    Raises
    ------
    DataError
        A missing manifest, a missing or unknown manifest column, an unknown label, an empty
        subject, a duplicate trial id, a manifest row whose file is missing or listed on an
        earlier row, an empty manifest,
        invalid ``dataset.json`` (a folder of that name, a ``frame`` that is not an object, a
        ``frame.aligned`` that is not a boolean), or any error of :func:`read_trial`.
    """
    root = Path(root)
    manifest = root / "manifest.csv"
    if not manifest.is_file():
        raise DataError("no manifest.csv: not a dataset in the trial layout", root)
    metadata_path = root / "dataset.json"
    if metadata_path.exists() and not metadata_path.is_file():
        # Skipped as absent, its metadata (the frame, its warning) would be lost unseen.
        raise DataError("not a file (a folder?): expected a JSON object", metadata_path)
    metadata = _read_metadata(metadata_path) if metadata_path.exists() else {}
    rows = iter_csv_rows(manifest)
    first = next(rows, None)
    header = [name.strip() for name in first[1]] if first is not None else []
    for name in MANIFEST_COLUMNS:
        if name not in header:
            raise DataError(f"missing column {name!r} (header: {','.join(header)})", manifest,
                            1, name)
    column = {name: header.index(name) for name in MANIFEST_COLUMNS}
    trials, seen, listed = [], {}, {}
    inside = root.resolve()
    for line, row in rows:
        if not row or all(not cell.strip() for cell in row):
            continue
        check_row_width(row, header, manifest, line)
        entry = {name: row[column[name]].strip() for name in MANIFEST_COLUMNS}
        if not TRIAL_ID_PATTERN.match(entry["trial_id"]):
            raise DataError(f"invalid trial id {entry['trial_id']!r}", manifest, line,
                            "trial_id")
        if entry["trial_id"] in seen:
            raise DataError(f"duplicate trial id {entry['trial_id']!r} (first on line "
                            f"{seen[entry['trial_id']]})", manifest, line, "trial_id")
        seen[entry["trial_id"]] = line
        if entry["label"] not in LABELS:
            raise DataError(f"unknown label {entry['label']!r}; expected one of "
                            f"{', '.join(LABELS)}", manifest, line, "label")
        if not entry["subject"]:
            raise DataError("empty subject", manifest, line, "subject")
        if not entry["subject"].isprintable():
            raise DataError(f"subject {entry['subject']!r} holds control characters", manifest,
                            line, "subject")
        trial_path = root / entry["file"]
        # Refused whether or not the target exists: a manifest names files of its own folder.
        if entry["file"] and (Path(entry["file"]).is_absolute()
                              or not trial_path.resolve().is_relative_to(inside)):
            raise DataError(f"trial file {entry['file']!r} is outside the dataset folder "
                            f"{root}", manifest, line, "file")
        if not entry["file"] or not trial_path.is_file():
            raise DataError(f"trial file {entry['file']!r} not found in {root}", manifest, line,
                            "file")
        # A row copied and given a new id but not a new file would count one recording twice.
        first = listed.setdefault(trial_path.resolve(), (line, entry["trial_id"]))
        if first[0] != line:
            raise DataError(f"trial file {entry['file']!r} is already listed on line {first[0]} "
                            f"(trial {first[1]})", manifest, line, "file")
        trials.append(read_trial(trial_path, entry["trial_id"], entry["label"],
                                 entry["subject"]))
    if not trials:
        raise DataError("the manifest lists no trials", manifest, 2)
    return Dataset(tuple(trials), metadata, root)


def _format_cell(value: float, decimals: int) -> str:
    if math.isnan(value):
        return ""
    text = f"{value:.{decimals}f}"
    # "-0.00000" and "0.00000" are the same number: write one spelling.
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text


def write_dataset(root: Path | str, trials: Iterable[Trial], metadata: Mapping | None = None,
                  position_decimals: int = 5, time_decimals: int = 4) -> Path:
    """Write trials in the trial layout, deterministically (same input, same bytes).

    Parameters
    ----------
    root : path-like
        Output folder; created if needed. Existing files of the same names are replaced, once
        every file is written (a write that fails leaves them as they were).
    trials : iterable of Trial
        Written in this order to ``manifest.csv`` and ``trials/<trial_id>.csv``.
    metadata : mapping, optional
        Written to ``dataset.json`` (sorted keys) with ``units`` set to ``"m"``.
    position_decimals, time_decimals : int
        Decimals written for positions (m) and times (s). NaN is written as an empty cell.

    Returns
    -------
    Path
        ``root``.

    Raises
    ------
    DataError
        When rounding to ``time_decimals`` would make timestamps non-increasing, or trial ids
        repeat.
    """
    root = Path(root)
    dataset = Dataset(tuple(trials), metadata or {})
    for trial in dataset.trials:
        if np.any(np.diff(np.round(trial.t, time_decimals)) <= 0):
            raise DataError(f"trial {trial.trial_id}: times collide at {time_decimals} decimals",
                            field="t")
    (root / "trials").mkdir(parents=True, exist_ok=True)
    # Every file is written beside its name and moved there once all are written: a write
    # that fails (a full disk, an interrupt) leaves the dataset already there as it was, not
    # its manifest over a mix of old and new trial files.
    # Through the csv module: a subject holding a comma or a quote (a folder named
    # "P01, day 2") is quoted, not written as a row with one cell too many.
    manifest = io.StringIO()
    rows = csv.writer(manifest, lineterminator="\n")
    rows.writerow(MANIFEST_COLUMNS)
    with StagedWrites() as files:
        for trial in dataset.trials:
            relative = f"trials/{trial.trial_id}.csv"
            columns = TRIAL_COLUMNS if trial.follower is not None else TRIAL_COLUMNS[:4]
            blocks = [trial.leader] if trial.follower is None else [trial.leader,
                                                                     trial.follower]
            positions = np.hstack(blocks)
            lines = [",".join(columns)]
            for time, row in zip(trial.t, positions, strict=True):
                cells = [_format_cell(time, time_decimals)]
                cells += [_format_cell(value, position_decimals) for value in row]
                lines.append(",".join(cells))
            files.write(root / relative, "\n".join(lines) + "\n")
            rows.writerow((trial.trial_id, trial.label, trial.subject, relative))
        files.write(root / "manifest.csv", manifest.getvalue())
        content = {**dict(dataset.metadata), "units": "m"}
        files.write(root / "dataset.json", json.dumps(content, indent=2, sort_keys=True) + "\n")
    return root


def _manifest_files(manifest: Path) -> list[str]:
    """The ``file`` cells of a valid manifest, stripped, in order, read as
    :func:`read_dataset` reads them (byte-order mark dropped, header names stripped, blank
    rows skipped)."""
    rows = iter_csv_rows(manifest)
    _, header = next(rows)
    column = [name.strip() for name in header].index("file")
    return [row[column].strip() for _, row in rows if any(cell.strip() for cell in row)]


def dataset_hash(root: Path | str) -> str:
    """SHA-256 over a dataset's files: manifest, ``dataset.json`` and every listed trial.

    The digest covers each file's relative path and bytes, in manifest order, so that two
    folders hash equal exactly when those files are byte for byte identical.

    Returns
    -------
    str
        64 hexadecimal digits.
    """
    root = Path(root)
    # Validates the folder first: a hash of an unreadable dataset would be meaningless.
    read_dataset(root)
    files = ["manifest.csv"]
    files += ["dataset.json"] if (root / "dataset.json").is_file() else []
    files += _manifest_files(root / "manifest.csv")
    digest = hashlib.sha256()
    for relative in files:
        digest.update(relative.encode() + b"\0" + (root / relative).read_bytes() + b"\0")
    return digest.hexdigest()


def _check_subjects(dataset: Dataset, subjects: set, what: str) -> None:
    """Refuse ``subjects`` the dataset lacks, naming its folder (``dataset.root``)."""
    unknown = subjects.difference(dataset.subjects)
    if unknown:
        raise DataError(f"unknown {what}(s) {', '.join(sorted(unknown))}; the dataset has "
                        f"{', '.join(dataset.subjects)}", dataset.root, field="subject")


def select_subjects(dataset: Dataset, subjects: Sequence[str]) -> Dataset:
    """The trials of ``subjects`` (any of the dataset's, all of them included), in order.

    Raises
    ------
    DataError
        A subject the dataset does not have.
    """
    wanted = set(subjects)
    _check_subjects(dataset, wanted, "subject")
    return Dataset(tuple(trial for trial in dataset.trials if trial.subject in wanted),
                   dataset.metadata, dataset.root)


def split_by_subject(dataset: Dataset, test_subjects: Sequence[str] | None = None,
                     test_fraction: float = 0.25,
                     rng: np.random.Generator | None = None) -> tuple[Dataset, Dataset]:
    """Split trials so that no subject appears on both sides.

    Parameters
    ----------
    dataset : Dataset
    test_subjects : sequence of str, optional
        The subjects held out. When omitted, ``round(test_fraction * n_subjects)`` subjects
        (at least 1, at most ``n_subjects - 1``) are drawn with ``rng``.
    test_fraction : float
        Fraction of subjects held out when ``test_subjects`` is not given, in (0, 1).
    rng : numpy.random.Generator, optional
        Required when ``test_subjects`` is not given.

    Returns
    -------
    (Dataset, Dataset)
        Train and test, each keeping the trials' order and the dataset metadata.

    Raises
    ------
    DataError
        Fewer than two subjects, an unknown test subject, or a split leaving a side empty.
    ValueError
        ``test_fraction`` outside (0, 1), or neither ``test_subjects`` nor ``rng`` given.
    """
    subjects = dataset.subjects
    if len(subjects) < 2:
        raise DataError(f"a subject-wise split needs at least 2 subjects, got {len(subjects)}",
                        dataset.root, field="subject")
    if test_subjects is None:
        if not 0.0 < test_fraction < 1.0:
            raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
        if rng is None:
            raise ValueError("pass rng (numpy.random.Generator) or test_subjects")
        n_test = min(max(round(test_fraction * len(subjects)), 1), len(subjects) - 1)
        test_subjects = rng.choice(np.array(subjects), size=n_test, replace=False).tolist()
    held_out = set(test_subjects)
    _check_subjects(dataset, held_out, "test subject")
    if held_out == set(subjects):
        raise DataError("every subject is in the test set: the training set would be empty",
                        dataset.root, field="subject")
    train = tuple(trial for trial in dataset.trials if trial.subject not in held_out)
    test = tuple(trial for trial in dataset.trials if trial.subject in held_out)
    return (Dataset(train, dataset.metadata, dataset.root),
            Dataset(test, dataset.metadata, dataset.root))


def frame_aligned(metadata: Mapping) -> bool:
    """Whether a dataset's ``dataset.json`` (``metadata``) leaves its frame as the trial layout
    has it, +y from the leader toward the follower: False only for an import that kept its
    source's horizontal axes (``import motive --no-align``: ``frame.aligned`` false, or, as
    imports before that key say it, ``frame.estimated_from`` beginning ``not aligned``)."""
    frame = metadata.get("frame")
    if not isinstance(frame, Mapping):
        return True
    return frame.get("aligned") is not False and not str(
        frame.get("estimated_from", "")).startswith("not aligned")


#: The direction from the leader's hand to the follower's at the exchange (horizontal)
#: further than this (degrees) from +y is not the trial layout's frame (in the shipped
#: dataset it is 1 degree off: both hands hold the object side by side along +y; a frame
#: turned by 90 degrees about z reads 90).
FRAME_DIRECTION_TOLERANCE_DEG = 45.0


def horizontal_angle_from_y(direction) -> float:
    """The angle (degrees, in [0, 180]) of ``direction``'s horizontal part (x, y) from +y."""
    return float(np.degrees(np.arctan2(abs(direction[0]), direction[1])))


def leader_to_follower_deg(trials) -> float | None:
    """The angle from +y (:func:`horizontal_angle_from_y`) of the median horizontal direction
    from the leader's wrist to the follower's at each handover's last sample where both are
    measured (the exchange, in the trial layout); None without such a sample."""
    directions = []
    for trial in trials:
        if trial.follower is None or trial.label != "handover":
            continue
        both = np.flatnonzero(np.all(np.isfinite(trial.leader), axis=1)
                              & np.all(np.isfinite(trial.follower), axis=1))
        if both.size:
            d = trial.follower[both[-1], :2] - trial.leader[both[-1], :2]
            if np.linalg.norm(d) > 0.0:
                directions.append(d / np.linalg.norm(d))
    if not directions:
        return None
    return horizontal_angle_from_y(np.median(np.array(directions), axis=0))


def frame_warning(dataset: Dataset) -> str | None:
    """The one-line warning for a dataset whose frame is not aligned (:func:`frame_aligned`)
    or whose recordings say +y is not the direction from the leader toward the follower
    (:func:`leader_to_follower_deg` beyond :data:`FRAME_DIRECTION_TOLERANCE_DEG`): models read
    +y so (the robot stands on it in ``replay --sim`` and ``live`` without ``--frame``; a
    model trained in one frame misreads trials of another). None otherwise."""
    if not frame_aligned(dataset.metadata):
        where = "dataset.json" if dataset.root is None else Path(dataset.root) / "dataset.json"
        return (f"{where}: the frame is not aligned (imported with --no-align): +y need not "
                "point from the leader toward the follower, as a model's frame takes it (the "
                "robot stands there in replay --sim and live; trials of another frame are "
                "misread)")
    angle = leader_to_follower_deg(dataset.trials)
    if angle is None or angle <= FRAME_DIRECTION_TOLERANCE_DEG:
        return None
    where = dataset.root if dataset.root is not None else "the dataset"
    return (f"{where}: the direction from the leader's hand to the follower's at the exchange "
            f"is {angle:.0f} degrees from +y, where the trial layout's frame has it (z up, +y "
            "from the leader toward the follower): a model trained on them places the "
            "simulated robot wrongly without --frame (replay --sim and live refuse it), and "
            "misreads trials of the layout's frame")
