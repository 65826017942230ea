"""Frame alignment shared by the importers: rotate about the vertical so that +y points from
the leader toward the follower, as the trial layout requires.
"""

from __future__ import annotations

import numpy as np

from dynamics.errors import DataError

__all__ = ["ALIGNED_AXES", "yaw_alignment", "yaw_deg", "frame_metadata", "check_subject"]


def yaw_alignment(directions: np.ndarray, names=None) -> np.ndarray:
    """The rotation about z that maps the mean horizontal leader-to-follower direction to +y.

    Parameters
    ----------
    directions : ndarray, shape (n_recordings, 3)
        Leader-to-follower vectors (m) in a z-up frame, one per recording; NaN rows ignored.
        Each is normalised horizontally before averaging, so every recording counts once.
    names : sequence of str, optional
        The recordings' names, for the error: which put the follower on which side.

    Returns
    -------
    ndarray, shape (3, 3)
        ``source2dataset``: a proper rotation, ``p_dataset = R @ p_source``.

    Raises
    ------
    DataError
        When no direction is available or they cancel out (partners swapping sides).
    """
    horizontal = np.asarray(directions, dtype=np.float64)[:, :2]
    names = list(names) if names is not None else [f"#{k + 1}" for k in range(len(horizontal))]
    usable = ~np.isnan(horizontal).any(axis=1)
    usable[usable] = np.linalg.norm(horizontal[usable], axis=1) > 1e-6
    names = [name for name, keep in zip(names, usable, strict=True) if keep]
    horizontal = horizontal[usable] / np.linalg.norm(horizontal[usable], axis=1)[:, None]
    mean = horizontal.mean(axis=0) if horizontal.size else np.zeros(2)
    if np.linalg.norm(mean) < 0.5:
        why = "no recording with both partners"
        if horizontal.size:
            # Sides as the first recording has them: those within 90 degrees of it, the rest.
            same = horizontal @ horizontal[0] > 0.0
            why = (f"the follower is on one side in {_listed(names, same)} and on another in "
                   f"{_listed(names, ~same)}" if (~same).any() else
                   "their horizontal directions cancel out")
        raise DataError(f"cannot tell where the follower is relative to the leader: {why} "
                        "(partners who swapped sides: import each side on its own, or pass "
                        "--no-align)", field="frame")
    mean /= np.linalg.norm(mean)
    # Rotate by the angle that takes (mean_x, mean_y) to (0, 1).
    angle = np.arctan2(mean[0], mean[1])
    cos, sin = np.cos(angle), np.sin(angle)
    return np.array([[cos, -sin, 0.0], [sin, cos, 0.0], [0.0, 0.0, 1.0]])


def _listed(names, chosen, most: int = 3) -> str:
    """The first ``most`` of ``names`` where ``chosen``, and how many more."""
    picked = [name for name, keep in zip(names, chosen, strict=True) if keep]
    more = f" and {len(picked) - most} more" if len(picked) > most else ""
    return ", ".join(picked[:most]) + more


#: The ``axes`` of an aligned dataset frame.
ALIGNED_AXES = "z up, +y from the leader toward the follower (right-handed)"


def yaw_deg(rotation: np.ndarray) -> float:
    """The angle (degrees, to 1e-4) of a rotation ``(3, 3)`` about z."""
    return round(float(np.degrees(np.arctan2(rotation[1, 0], rotation[0, 0]))), 4)


def frame_metadata(source2dataset: np.ndarray, source: str, estimated_from: str,
                   aligned: bool = True) -> dict:
    """The ``frame`` entry of ``dataset.json`` describing an applied rotation; ``aligned``:
    whether it makes +y point from the leader toward the follower (False: the source's
    horizontal axes kept, read by :func:`sim.data.recordings.frame_warning`)."""
    return {
        "name": "dyad" if aligned else "source",
        "axes": (ALIGNED_AXES if aligned else
                 "z up, the source's horizontal axes (+y not aligned from the leader toward "
                 "the follower)"),
        "aligned": aligned,
        "source_frame": source,
        "source2dataset": np.round(source2dataset, 9).tolist(),
        "yaw_deg": yaw_deg(source2dataset),
        "estimated_from": estimated_from,
        "origin": "the source's origin (positions rotated, not translated)",
    }


def check_subject(subject: str | None) -> None:
    """Refuse an importer's ``--subject`` (None: each trial's default) that no manifest keeps
    as given: empty, with surrounding spaces or control characters. Checked before any file
    is read."""
    if subject is not None and (not subject or subject != subject.strip()
                                or not subject.isprintable()):
        raise DataError(f"--subject {subject!r}: "
                        + ("empty" if not subject.strip() else "surrounding spaces or control "
                           "characters") + ": a manifest keeps a subject as a plain name",
                        field="subject")
