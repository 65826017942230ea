"""Import the KTH-RPL human-human handovers dataset (Khanna et al., MIT licence).

Each handover is a folder of 30 CSV files recorded at 120 Hz with one header row: 13
upper-body frames per person (``giver_*_pose_saved.csv``, ``taker_*_pose_saved.csv``:
``x,y,z,q0,q1,q2,q3``, metres, z up), the baton's pose and three wrenches. The importer maps the
giver's right hand to the leader and the taker's right hand to the follower, labels every trial
``handover``, and moves each handover rigidly into a dyad frame of its own: rotated about z so
that +y points from its giver toward its taker (the direction between the two chests, or the
two right hands when a chest file is absent, averaged over that handover), about the dyad's
centre, which is then translated horizontally to x = y = 0 (heights kept: z = 0 stays the
floor). Each trial's angle and translation are recorded in ``dataset.json``. One rotation for
the whole import would not do: the dataset's ``handovers_reverse`` folders hold the pair's
handovers the other way, giver and taker in each other's places; and a rotation about the
capture's origin alone put a reversed handover at the same spot of the room elsewhere in the
dataset, ever further the further that spot from the origin (0.3 m for the sample, whose
hands meet 0.15 m from it).

The dyad's centre is the midpoint between the two chests (the two right hands without chest
files), averaged over the handover: it is what two people standing to hand over keep still
(the sample's chest midpoint moves 3 cm sideways and 8 mm along the dyad over 6.7 s, while the
hands travel a metre), so its mean depends neither on when the recording starts or stops nor
on a first sample that may be occluded or taken while a partner steps in; it is the same point
whichever partner gives, so a pair's forward and reverse handovers at one place share it; and
it is the counterpart of the synthetic dataset's origin under the table between the partners,
a point a live session can see before the exchange. The exchange point is not used: centring
each trial on it would erase where, between the partners, the object changes hands, which is
what the handover point's attractor learns. The hands' meeting point is therefore at its own
place relative to the dyad: a reverse handover swaps the partners, so the same room spot is,
seen from the new giver, mirrored through the centre ((x, y) -> (-x, -y)).

The dataset's layout is ``PairN/SettingK/SetM/handovers[_reverse]/<handover>/`` (Pair 13 in two
folders, ``Pair13_part1`` and ``Pair13_part2``): a trial's subject is its pair, the folder
``PairN`` it lies in (the import's source or a folder under it, not one above), so that
subject-wise splits keep both partners' handovers, in either role, on one side.

Each trial ends at its exchange, the two right hands' closest approach (:func:`exchange_index`),
as a handover demonstration does (the shipped dataset's end within a second of it): a KTH
recording goes on for seconds after it, with the giver's retraction, faster than the reach
(1.2 against 0.57 m/s in the sample), which every segmentation of the leader's main motion
would otherwise pick, so that training learned the rest pose after it as the handover point.
``whole=True`` keeps the whole recording (to study the retraction or the taker's departure).
The dyad's frame is estimated from the whole recording either way.

Note: the hand frames hold the baton by its ends, so at the exchange the two right-hand frames
are about a baton's length (~0.4 m) apart, with the baton midway between them.
"""

from __future__ import annotations

import re
import shutil
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dynamics.errors import DataError
from intent.demonstrations import MIN_DEMONSTRATION_SPAN_M, track_span_m
from sim.data.importers.frames import ALIGNED_AXES, check_subject, yaw_alignment, yaw_deg
from sim.data.recordings import (
    Trial,
    check_row_width,
    check_trial,
    delimiter_hint,
    parse_number,
    read_csv_rows,
    trial_id_from,
    write_dataset,
)

__all__ = ["RATE_HZ", "KthHandover", "read_pose", "find_handovers", "read_handover",
           "exchange_index", "pair_of", "import_kth"]

RATE_HZ = 120.0
LEADER_FILE = "giver_RHand_pose_saved.csv"
FOLLOWER_FILE = "taker_RHand_pose_saved.csv"
BATON_FILE = "baton_pose_saved.csv"
CHEST_FILES = ("giver_chest_pose_saved.csv", "taker_chest_pose_saved.csv")
POSE_COLUMNS = ("x", "y", "z")
#: A pair's folder in the dataset's layout (``Pair7``; ``Pair13_part2`` is Pair 13's second).
PAIR_FOLDER = re.compile(r"^(pair\d+)(?:_part\d+)?$", re.IGNORECASE)
#: The width of the running median of the hands' distance that finds the exchange (samples,
#: 0.11 s at 120 Hz): longer than a marker swap's few frames, shorter than the exchange.
EXCHANGE_MEDIAN_SAMPLES = 13
#: The subject of a handover outside any pair's folder.
DEFAULT_SUBJECT = "kth"


@dataclass(frozen=True, eq=False)
class KthHandover:
    """One KTH handover in the source frame (m, z up), ``(n_steps, 3)`` float64 arrays.

    Parameters
    ----------
    folder : Path
    giver_hand, taker_hand : ndarray, shape (n_steps, 3)
        Right-hand frame positions.
    baton : ndarray, shape (n_steps, 3) or None
        The object's position.
    direction : ndarray, shape (3,)
        Giver-to-taker vector (m): chest to chest if available, else hand to hand, time-averaged.
    centre : ndarray, shape (3,)
        The dyad's centre (m): the midpoint between the chests if available, else between the
        hands, time-averaged.
    giver_lines, taker_lines : ndarray, shape (n_steps,)
        The line of each sample in the giver's and the taker's hand file (for messages).
    """

    folder: Path
    giver_hand: np.ndarray
    taker_hand: np.ndarray
    baton: np.ndarray | None
    direction: np.ndarray
    centre: np.ndarray
    giver_lines: np.ndarray
    taker_lines: np.ndarray

    def __post_init__(self):
        n_steps = self.giver_hand.shape[0]
        for name in ("giver_hand", "taker_hand", "baton"):
            value = getattr(self, name)
            if value is not None and value.shape != (n_steps, 3):
                raise DataError(f"{name} has {value.shape[0]} samples, the giver's hand "
                                f"{n_steps}", self.folder, field=name)


def read_pose(path: Path) -> np.ndarray:
    """The positions of one ``*_pose_saved.csv`` file.

    Returns
    -------
    ndarray, shape (n_steps, 3)
        Metres; NaN for empty or ``nan`` cells.

    Raises
    ------
    DataError
        Missing file or columns (with a hint for a file separated by semicolons or tabs),
        short rows, non-numeric cells, no samples.
    """
    return _read_pose(path)[0]


def _read_pose(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """:func:`read_pose`'s positions ``(n_steps, 3)`` (m) and each sample's line
    ``(n_steps,)``."""
    if not path.is_file():
        raise DataError("missing file of the handover", path)
    rows = read_csv_rows(path)
    header = [name.strip() for name in rows[0]] if rows else []
    for name in POSE_COLUMNS:
        if name not in header:
            raise DataError(f"missing column {name!r} (header: {','.join(header)})"
                            f"{delimiter_hint(header, 'the KTH dataset')}", path, 1, name)
    columns = [header.index(name) for name in POSE_COLUMNS]
    values, lines = [], []
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        lines.append(line)
        check_row_width(row, header, path, line, needed=max(columns) + 1,
                        trailing_empty=True)
        values.append([parse_number(row[column], path, line, name)
                       for name, column in zip(POSE_COLUMNS, columns, strict=True)])
    if not values:
        raise DataError("no samples after the header", path, 2)
    return np.array(values, dtype=np.float64), np.array(lines)


def find_handovers(source: Path | str) -> list[Path]:
    """The handover folders at or under ``source`` (those holding the giver's right hand file).

    Raises
    ------
    DataError
        ``source`` is missing or holds no handover folder.
    """
    source = Path(source)
    if not source.is_dir():
        raise DataError("not a folder", source)
    if (source / LEADER_FILE).is_file():
        return [source]
    folders = sorted(path.parent for path in source.rglob(LEADER_FILE))
    if not folders:
        raise DataError(f"no KTH handover folder (with {LEADER_FILE}) found", source)
    return folders


def read_handover(folder: Path | str) -> KthHandover:
    """Read one handover folder (source frame).

    Raises
    ------
    DataError
        Any missing or malformed file, files of different lengths, a giver's or a taker's hand
        with no sample, a giver's hand that moves less than
        :data:`~intent.demonstrations.MIN_DEMONSTRATION_SPAN_M`.
    """
    folder = Path(folder)
    (giver, giver_lines), (taker, taker_lines) = (_read_pose(folder / name)
                                                  for name in (LEADER_FILE, FOLLOWER_FILE))
    baton = read_pose(folder / BATON_FILE) if (folder / BATON_FILE).is_file() else None
    if taker.shape != giver.shape:
        raise DataError(f"{taker.shape[0]} samples, {LEADER_FILE} has {giver.shape[0]}",
                        folder / FOLLOWER_FILE)
    if np.isnan(giver).all():
        # It would import as a trial every reader refuses (no leader sample).
        raise DataError("no sample: every position cell is missing", folder / LEADER_FILE, 2,
                        "x")
    if np.isnan(taker).all():
        # It would import as a trial without a follower, the taker's motion silently lost.
        raise DataError("no sample: every position cell is missing", folder / FOLLOWER_FILE, 2,
                        "x")
    span = track_span_m(giver)
    if span is not None and span < MIN_DEMONSTRATION_SPAN_M:
        # As the Motive import refuses it: a handover is a reach of tens of centimetres.
        raise DataError(f"the giver's hand moves {1e3 * span:.3g} mm over the whole handover, a "
                        "reach is tens of centimetres (lengths not in metres, or not the "
                        "moving hand)", folder / LEADER_FILE, 2, "x")
    if all((folder / name).is_file() for name in CHEST_FILES):
        giver_ref, taker_ref = (read_pose(folder / name) for name in CHEST_FILES)
        for name, ref in zip(CHEST_FILES, (giver_ref, taker_ref), strict=True):
            if ref.shape != giver.shape:
                raise DataError(f"{ref.shape[0]} samples, {LEADER_FILE} has "
                                f"{giver.shape[0]}", folder / name)
    else:
        giver_ref, taker_ref = giver, taker
    with warnings.catch_warnings():
        # All-NaN columns give NaN (no sample of both at once), refused by the alignment.
        warnings.simplefilter("ignore", RuntimeWarning)
        direction = np.nanmean(taker_ref - giver_ref, axis=0)
        centre = np.nanmean((giver_ref + taker_ref) / 2, axis=0)
    return KthHandover(folder, giver, taker, baton, direction, centre, giver_lines,
                       taker_lines)


def exchange_index(handover: KthHandover) -> int:
    """The sample of the exchange: the two right hands' closest approach (the hands hold the
    baton by its ends, about 0.4 m apart then), their distance taken as the median over
    :data:`EXCHANGE_MEDIAN_SAMPLES` samples around each (the samples where both are seen), so
    that a marker swap of a few frames does not make one."""
    distance = np.linalg.norm(handover.giver_hand - handover.taker_hand, axis=1)
    if not np.isfinite(distance).any():
        # Never both seen at once: refused by the alignment, which needs both.
        return 0
    half = EXCHANGE_MEDIAN_SAMPLES // 2
    padded = np.pad(distance, half, constant_values=np.nan)
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1)
    with warnings.catch_warnings():
        # A window with no sample of both gives NaN, never the minimum.
        warnings.simplefilter("ignore", RuntimeWarning)
        return int(np.nanargmin(np.nanmedian(windows, axis=1)))


def _until_exchange(handover: KthHandover) -> int:
    """How many samples a trial keeps: up to and including :func:`exchange_index`.

    Raises
    ------
    DataError
        The giver's hand does not move before the exchange (naming the exchange's line).
    """
    exchange = exchange_index(handover)
    span = track_span_m(handover.giver_hand[:exchange + 1])
    # A recording of one sample is refused as such by check_trial.
    if (span is None and track_span_m(handover.giver_hand) is not None
            or span is not None and span < MIN_DEMONSTRATION_SPAN_M):
        moved = "has fewer than 2 samples" if span is None else f"moves {1e3 * span:.3g} mm"
        raise DataError(f"the giver's hand {moved} before the exchange (the hands' closest "
                        f"approach, this line): no reach toward the taker is recorded (give "
                        f"--whole to import the whole recording)", handover.folder / LEADER_FILE,
                        int(handover.giver_lines[exchange]), "x")
    return exchange + 1


def _trial_id(folder: Path, source: Path) -> str:
    relative = folder.relative_to(source).as_posix() if folder != source else folder.name
    return trial_id_from(relative, "handover")


def pair_of(folder: Path | str, source: Path | str) -> str | None:
    """The pair a handover ``folder`` at or under the import's ``source`` belongs to: the name
    of the nearest folder named ``PairN`` in the dataset's layout, from ``folder`` up to
    ``source`` (both included, nothing above: a ``pair2`` folder the data happens to be kept
    in is not a subject), its ``_partK`` left out (``Pair13``); None when there is none."""
    folder, source = Path(folder).resolve(), Path(source).resolve()
    names = [source.name, *folder.relative_to(source).parts]
    for name in reversed(names):
        match = PAIR_FOLDER.match(name)
        if match:
            return match.group(1)
    return None


def _source_of(handover: KthHandover):
    """:func:`sim.data.recordings.check_trial`'s ``locate`` for a handover's trial: the hand
    file and line a sample came from; the field is the trial column (the horizontal axes are
    rotated) or the wrist."""
    def locate(row: int, column: str) -> tuple[Path, int, str]:
        if column.startswith("follower"):
            return handover.folder / FOLLOWER_FILE, int(handover.taker_lines[row]), column
        return handover.folder / LEADER_FILE, int(handover.giver_lines[row]), column
    return locate


def _alignment(handover: KthHandover) -> tuple[np.ndarray, np.ndarray]:
    """``source2dataset`` of one handover, ``p_dataset = R @ p_source + t``: ``R`` (3, 3) the
    rotation about z that makes +y its own giver-to-taker direction, ``t`` (3,) (m, 1 um
    resolution, z = 0) the translation that puts its centre at x = y = 0, its height kept."""
    try:
        rotation = yaw_alignment(handover.direction[None, :])
    except DataError as error:
        raise DataError(error.reason, handover.folder, field=error.field) from None
    centre = rotation @ handover.centre
    # The direction had samples of both partners, so the centre has too.
    translation = np.round(np.array([-centre[0], -centre[1], 0.0]), 6) + 0.0
    return rotation, translation


def import_kth(source: Path | str, out: Path | str, subject: str | None = None,
               on_handover: Callable[[str], None] | None = None, whole: bool = False) -> Path:
    """Convert one handover folder, or a folder of them, into the trial layout at ``out``.

    Parameters
    ----------
    source : path-like
        A handover folder or any folder containing handover folders (searched recursively).
    out : path-like
        Output dataset folder.
    subject : str, optional
        Subject name written to the manifest for every trial; by default each handover's pair
        (:func:`pair_of`: a ``PairN`` folder at or under ``source``), ``"kth"`` for a handover
        outside any pair's folder.
    on_handover : callable, optional
        Called with each trial id once read (progress reporting).
    whole : bool
        Keep each whole recording; by default a trial ends at its exchange
        (:func:`exchange_index`, recorded in ``dataset.json`` either way).

    Returns
    -------
    Path
        ``out``. A ``LICENSE`` file found in ``source`` is copied beside the manifest.

    Raises
    ------
    DataError
        An invalid ``subject`` (before any file is read), any error of
        :func:`read_handover`, a duplicate trial id, a giver's hand that does not move before
        the exchange (without ``whole``), or a trial that
        :func:`sim.data.recordings.check_trial` refuses (what every reader of the written
        dataset would refuse), naming the source file and line.
    """
    check_subject(subject)
    source = Path(source)
    handovers = []
    for folder in find_handovers(source):
        handovers.append(read_handover(folder))
        if on_handover is not None:
            on_handover(_trial_id(folder, source))
    trials, taken, yaws, translations, exchanges = [], {}, {}, {}, {}
    for handover in handovers:
        # A trial id is the folder's path made safe for a file name: two folders can make one.
        trial_id = _trial_id(handover.folder, source)
        if trial_id in taken:
            raise DataError(f"its trial id {trial_id!r} is already taken by {taken[trial_id]}: "
                            "rename one of the two folders", handover.folder, field="trial_id")
        taken[trial_id] = handover.folder
        rotation, translation = _alignment(handover)
        yaws[trial_id] = yaw_deg(rotation)
        translations[trial_id] = translation.tolist()
        exchanges[trial_id] = round(exchange_index(handover) / RATE_HZ, 6)
        kept = handover.giver_hand.shape[0] if whole else _until_exchange(handover)
        t = np.arange(kept) / RATE_HZ
        name = (subject if subject is not None
                else pair_of(handover.folder, source) or DEFAULT_SUBJECT)
        trial = Trial(trial_id, "handover", name, t,
                      handover.giver_hand[:kept] @ rotation.T + translation,
                      handover.taker_hand[:kept] @ rotation.T + translation)
        check_trial(trial, _source_of(handover))
        trials.append(trial)
    metadata = {
        "rate_hz": RATE_HZ,
        "frame": {
            "name": "dyad",
            "axes": ALIGNED_AXES,
            "aligned": True,
            "source_frame": "KTH motion capture (metres, z up)",
            "estimated_from": "each handover's own mean horizontal giver-chest to taker-chest "
                              "direction",
            "yaw_deg_by_trial": yaws,
            "translation_m_by_trial": translations,
            "origin": "the floor under each handover's dyad centre, the mean midpoint between "
                      "the two chests, or right hands without chest files (p_dataset = "
                      "R p_source + t: R the rotation about z by the trial's yaw, t its "
                      "translation)",
        },
        "source": f"KTH-RPL human-human handovers dataset (Khanna et al.): {source.name}",
        "licence": "MIT (see LICENSE)",
        "mapping": {"leader": LEADER_FILE, "follower": FOLLOWER_FILE, "label": "handover"},
        "exchange_t_by_trial": exchanges,
        "cut": None if whole else "each trial ends at its exchange_t (s), the two right hands' "
                                  "closest approach; the recording goes on after it",
        "importer": "resonance dataset import kth",
    }
    out = write_dataset(out, trials, metadata)
    if (source / "LICENSE").is_file():
        shutil.copyfile(source / "LICENSE", out / "LICENSE")
    return out
