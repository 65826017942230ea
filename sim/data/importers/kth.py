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

Each trial ends at its exchange (:func:`find_exchange`): the two right hands' closest
approach while both hold the baton (each within :data:`HOLD_M` of its centre), as a handover
demonstration does (the shipped dataset's end within a second of it): a KTH recording goes on
for seconds after it, with the giver's retraction, faster than the reach (1.38 against 0.69
m/s in the sample), which every segmentation of the leader's main motion would otherwise
pick, so that training learned the rest pose after it as the handover point. The hands'
distance is read through a running median, so that a marker swap of a few frames, or the
hands passing each other before or after, makes no exchange. ``whole=True`` keeps the whole
recording (to study the retraction or the taker's departure). The dyad's frame is estimated
from the whole recording either way.

Note: the hand frames hold the baton by its ends, so at the exchange the two right-hand frames
are about a baton's length (~0.4 m) apart, with the baton midway between them.
"""

from __future__ import annotations

import dataclasses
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
           "Exchange", "find_exchange", "pair_of", "import_kth"]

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
#: The fewest samples with both hands seen in a median's window for it to count (a window at
#: the edge of a gap resting on one or two samples would let a stray frame be the exchange).
EXCHANGE_MEDIAN_MIN_SEEN = 7
#: A hand holds the baton when its frame is within this of the baton's centre (m): the hand
#: frames hold it by its ends, 0.20-0.23 m from its centre in the sample.
HOLD_M = 0.25
#: How much closer the hands must come before the exchange than they were at their farthest
#: before it (m): a handover is a reach of tens of centimetres toward each other.
MIN_APPROACH_M = 0.10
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


@dataclass(frozen=True)
class Exchange:
    """Where a handover's object changes hands.

    Parameters
    ----------
    index : int
        The sample (row of the hand files, 0 the first sample).
    distance_m : float
        The hands' running-median distance there (m).
    found_in : str
        ``"both hands on the baton"`` or, without a baton file or a sample of both hands on
        it, ``"the whole recording"``.
    """

    index: int
    distance_m: float
    found_in: str


def _running_median(values: np.ndarray) -> np.ndarray:
    """The median ``(n,)`` over :data:`EXCHANGE_MEDIAN_SAMPLES` samples centred on each of
    ``values (n,)``, NaN where fewer than :data:`EXCHANGE_MEDIAN_MIN_SEEN` are finite or the
    sample itself is not."""
    half = EXCHANGE_MEDIAN_SAMPLES // 2
    windows = np.lib.stride_tricks.sliding_window_view(
        np.pad(values, half, constant_values=np.nan), 2 * half + 1)
    seen = np.isfinite(windows).sum(axis=1)
    median = np.full(values.shape, np.nan)
    counted = (seen >= EXCHANGE_MEDIAN_MIN_SEEN) & np.isfinite(values)
    if counted.any():
        median[counted] = np.nanmedian(windows[counted], axis=1)
    return median


def find_exchange(handover: KthHandover) -> Exchange | None:
    """The exchange: the sample, of those where both hands are seen, of the hands' least
    running-median distance (:func:`_running_median`; of a tie, the least raw distance),
    searched where both hands hold the baton (:data:`HOLD_M`), or in the whole recording
    without a baton file or a sample of both on it. None when no sample can tell (both hands
    never seen together long enough)."""
    raw = np.linalg.norm(handover.giver_hand - handover.taker_hand, axis=1)
    distance = _running_median(raw)
    found_in = "the whole recording"
    if handover.baton is not None:
        with np.errstate(invalid="ignore"):
            holding = ((np.linalg.norm(handover.baton - handover.giver_hand, axis=1) <= HOLD_M)
                       & (np.linalg.norm(handover.baton - handover.taker_hand, axis=1)
                          <= HOLD_M))
        if np.isfinite(distance[holding]).any():
            distance = np.where(holding, distance, np.nan)
            found_in = "both hands on the baton"
    if not np.isfinite(distance).any():
        return None
    tied = np.flatnonzero(distance == np.nanmin(distance))
    index = int(tied[np.argmin(raw[tied])])
    return Exchange(index, float(distance[index]), found_in)


def _until_exchange(handover: KthHandover, exchange: Exchange | None) -> int:
    """How many samples a trial keeps: up to and including the ``exchange``.

    Raises
    ------
    DataError
        No exchange found, the hands not coming :data:`MIN_APPROACH_M` closer before it than
        at their farthest, or the giver's hand not moving before it (naming its line).
    """
    where = handover.folder / LEADER_FILE
    remedy = ("fix or move this handover out of the import, or give --whole to keep every "
              "recording whole")
    if exchange is None:
        raise DataError(f"no exchange: the two hands are never seen together for "
                        f"{EXCHANGE_MEDIAN_MIN_SEEN} samples in "
                        f"{EXCHANGE_MEDIAN_SAMPLES} ({remedy})", where, 2, "x")
    line = int(handover.giver_lines[exchange.index])
    before = _running_median(np.linalg.norm(handover.giver_hand - handover.taker_hand,
                                            axis=1))[:exchange.index + 1]
    approach = float(np.nanmax(before)) - exchange.distance_m
    if approach < MIN_APPROACH_M:
        raise DataError(f"the hands come {1e2 * approach:.3g} cm closer before the exchange "
                        f"(their closest, {exchange.distance_m:.3f} m apart, this line, in "
                        f"{exchange.found_in}) than at their farthest, a handover's reach "
                        f"is tens of centimetres ({remedy})", where, line, "x")
    span = track_span_m(handover.giver_hand[:exchange.index + 1])
    # A recording of one sample is refused as such by check_trial.
    if (span is None and track_span_m(handover.giver_hand) is not None
            or span is not None and span < MIN_DEMONSTRATION_SPAN_M):
        moved = "has fewer than 2 samples" if span is None else f"moves {1e3 * span:.3g} mm"
        raise DataError(f"the giver's hand {moved} before the exchange (the hands' closest "
                        f"approach, this line): no reach toward the taker is recorded "
                        f"({remedy})", where, line, "x")
    return exchange.index + 1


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
        (:func:`find_exchange`, recorded in ``dataset.json`` either way).

    Returns
    -------
    Path
        ``out``. A ``LICENSE`` file found in ``source`` is copied beside the manifest.

    Raises
    ------
    DataError
        An invalid ``subject`` (before any file is read), any error of
        :func:`read_handover`, a duplicate trial id, without ``whole`` a handover whose
        exchange is not found or shows no reach before it, or a trial that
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
        exchange = find_exchange(handover)
        if exchange is not None:
            exchanges[trial_id] = {"t_s": round(exchange.index / RATE_HZ, 6),
                                   "hands_m": round(exchange.distance_m, 4),
                                   "found_in": exchange.found_in}
        name = (subject if subject is not None
                else pair_of(handover.folder, source) or DEFAULT_SUBJECT)
        trial = Trial(trial_id, "handover", name,
                      np.arange(handover.giver_hand.shape[0]) / RATE_HZ,
                      handover.giver_hand @ rotation.T + translation,
                      handover.taker_hand @ rotation.T + translation)
        # The whole recording is checked, cut or not: a fault after the exchange is one of
        # the recording too.
        check_trial(trial, _source_of(handover))
        if not whole:
            kept = _until_exchange(handover, exchange)
            trial = dataclasses.replace(trial, t=trial.t[:kept], leader=trial.leader[:kept],
                                        follower=trial.follower[:kept])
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
        "exchange_by_trial": exchanges,
        "cut": None if whole else "each trial ends at its exchange, the sample t_s (s) of "
                                  "the two right hands' closest approach (hands_m apart, "
                                  "running median) while both hold the baton; the recording "
                                  "goes on after it",
        "importer": "resonance dataset import kth",
    }
    out = write_dataset(out, trials, metadata)
    if (source / "LICENSE").is_file():
        shutil.copyfile(source / "LICENSE", out / "LICENSE")
    return out
