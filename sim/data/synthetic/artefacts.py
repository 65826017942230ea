"""What an optical motion-capture system does to a clean wrist trajectory: marker jitter,
occlusion gaps (NaN runs), rare outliers (a ghost marker or two markers swapping labels when they
come close) and dropped frames.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ARTEFACT_PARAMETERS", "add_jitter", "add_gaps", "add_ghost", "swap_labels",
           "kept_frames"]

#: Rates and sizes of the capture artefacts; documented in ``datasets/hhi/README.md``.
ARTEFACT_PARAMETERS = {
    "jitter_sd_m": (0.0003, 0.0008),
    "gaps_per_wrist_per_trial": 0.7,
    "gap_length_samples": (2, 40),
    "gap_length_mean_samples": 10.0,
    "ghost_probability_per_wrist": 0.04,
    "ghost_offset_m": (0.03, 0.12),
    "ghost_length_samples": (1, 3),
    "swap_probability_per_handover": 0.08,
    "swap_length_samples": (2, 5),
    "frame_drop_probability": 0.002,
}


def add_jitter(rng: np.random.Generator, positions: np.ndarray) -> np.ndarray:
    """White marker jitter with a per-trial level drawn uniformly in ``jitter_sd_m`` (m).

    Parameters
    ----------
    rng : numpy.random.Generator
    positions : ndarray, shape (n_steps, 3)
        Clean positions (m).

    Returns
    -------
    ndarray, shape (n_steps, 3)
    """
    sd = rng.uniform(*ARTEFACT_PARAMETERS["jitter_sd_m"])
    return positions + rng.normal(0.0, sd, positions.shape)


def add_gaps(rng: np.random.Generator, positions: np.ndarray) -> np.ndarray:
    """Occlusions: a Poisson number of NaN runs with geometric lengths, uniformly placed.

    Parameters
    ----------
    rng : numpy.random.Generator
    positions : ndarray, shape (n_steps, 3)

    Returns
    -------
    ndarray, shape (n_steps, 3)
        A copy with whole rows set to NaN inside each gap.
    """
    out = np.array(positions, dtype=np.float64)
    shortest, longest = ARTEFACT_PARAMETERS["gap_length_samples"]
    mean = ARTEFACT_PARAMETERS["gap_length_mean_samples"]
    for _ in range(rng.poisson(ARTEFACT_PARAMETERS["gaps_per_wrist_per_trial"])):
        length = int(min(shortest - 1 + rng.geometric(1.0 / (mean - shortest + 1)), longest))
        start = int(rng.integers(0, max(out.shape[0] - length, 1)))
        out[start:start + length] = np.nan
    return out


def add_ghost(rng: np.random.Generator, positions: np.ndarray) -> tuple[np.ndarray, int]:
    """With a small probability, a few samples jump to a nearby stray marker.

    Parameters
    ----------
    rng : numpy.random.Generator
    positions : ndarray, shape (n_steps, 3)

    Returns
    -------
    positions : ndarray, shape (n_steps, 3)
    n_outliers : int
        Number of corrupted samples.
    """
    out = np.array(positions, dtype=np.float64)
    if rng.random() >= ARTEFACT_PARAMETERS["ghost_probability_per_wrist"]:
        return out, 0
    shortest, longest = ARTEFACT_PARAMETERS["ghost_length_samples"]
    length = int(rng.integers(shortest, longest + 1))
    start = int(rng.integers(0, out.shape[0] - length))
    direction = rng.normal(size=3)
    offset = rng.uniform(*ARTEFACT_PARAMETERS["ghost_offset_m"]) * direction / np.linalg.norm(
        direction)
    out[start:start + length] += offset
    return out, length


def swap_labels(rng: np.random.Generator, leader: np.ndarray, follower: np.ndarray,
                around: int) -> tuple[np.ndarray, np.ndarray, int]:
    """With a small probability, the two wrist labels swap for a few samples near ``around``.

    Labelling swaps happen when two markers come close, as the wrists do at the exchange.

    Parameters
    ----------
    rng : numpy.random.Generator
    leader, follower : ndarray, shape (n_steps, 3)
    around : int
        Sample index of the exchange.

    Returns
    -------
    leader, follower : ndarray, shape (n_steps, 3)
    n_outliers : int
        Number of swapped samples (in each wrist).
    """
    leader, follower = np.array(leader), np.array(follower)
    if rng.random() >= ARTEFACT_PARAMETERS["swap_probability_per_handover"]:
        return leader, follower, 0
    shortest, longest = ARTEFACT_PARAMETERS["swap_length_samples"]
    length = int(rng.integers(shortest, longest + 1))
    start = int(np.clip(around + rng.integers(-10, 10), 0, leader.shape[0] - length))
    window = slice(start, start + length)
    leader[window], follower[window] = follower[window].copy(), leader[window].copy()
    return leader, follower, length


def kept_frames(rng: np.random.Generator, n_steps: int) -> np.ndarray:
    """Indices of the frames that survive rare frame drops (the first and last always do).

    Returns
    -------
    ndarray of int, shape (n_kept,)
    """
    keep = rng.random(n_steps) >= ARTEFACT_PARAMETERS["frame_drop_probability"]
    keep[0] = keep[-1] = True
    return np.flatnonzero(keep)
