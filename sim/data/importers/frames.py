"""Frame alignment shared by the importers: rotate about the vertical so that +y points from
the leader toward the follower, as the trial layout requires.
"""

from __future__ import annotations

import numpy as np

from dynamics.errors import DataError

__all__ = ["yaw_alignment", "frame_metadata"]


def yaw_alignment(directions: np.ndarray) -> np.ndarray:
    """The rotation about z that maps the mean horizontal leader-to-follower direction to +y.

    Parameters
    ----------
    directions : ndarray, shape (n_recordings, 3)
        Leader-to-follower vectors (m) in a z-up frame, one per recording; NaN rows ignored.
        Each is normalised horizontally before averaging, so every recording counts once.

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
    horizontal = horizontal[~np.isnan(horizontal).any(axis=1)]
    norms = np.linalg.norm(horizontal, axis=1)
    horizontal = horizontal[norms > 1e-6] / norms[norms > 1e-6, None]
    mean = horizontal.mean(axis=0) if horizontal.size else np.zeros(2)
    if np.linalg.norm(mean) < 0.5:
        raise DataError("cannot tell where the follower is relative to the leader: no "
                        "consistent horizontal direction between them", field="frame")
    mean /= np.linalg.norm(mean)
    # Rotate by the angle that takes (mean_x, mean_y) to (0, 1).
    angle = np.arctan2(mean[0], mean[1])
    cos, sin = np.cos(angle), np.sin(angle)
    return np.array([[cos, -sin, 0.0], [sin, cos, 0.0], [0.0, 0.0, 1.0]])


def frame_metadata(source2dataset: np.ndarray, source: str, estimated_from: str,
                   aligned: bool = True) -> dict:
    """The ``frame`` entry of ``dataset.json`` describing an applied rotation; ``aligned``:
    whether it makes +y point from the leader toward the follower (False: the source's
    horizontal axes kept, read by :func:`sim.data.recordings.frame_warning`)."""
    yaw = float(np.degrees(np.arctan2(source2dataset[1, 0], source2dataset[0, 0])))
    return {
        "name": "dyad" if aligned else "source",
        "axes": ("z up, +y from the leader toward the follower (right-handed)" if aligned else
                 "z up, the source's horizontal axes (+y not aligned from the leader toward "
                 "the follower)"),
        "aligned": aligned,
        "source_frame": source,
        "source2dataset": np.round(source2dataset, 9).tolist(),
        "yaw_deg": round(yaw, 4),
        "estimated_from": estimated_from,
        "origin": "the source's origin (positions rotated, not translated)",
    }
