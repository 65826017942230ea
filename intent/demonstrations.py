"""What a recorded leader track must show to demonstrate a handover or a placement: that it
moves (a still track, a dead marker or lengths in the wrong unit, demonstrates nothing).

Shared by training (:func:`intent.training.training_trials`) and the Motive import
(:mod:`sim.data.importers.motive`), which refuse such a track each in its own words; kept
apart from :mod:`intent.training` so that an import does not load what training needs.
"""

from __future__ import annotations

import numpy as np

__all__ = ["MIN_DEMONSTRATION_SPAN_M", "track_span_m"]

#: The least a demonstration's leader wrist travels (m; :func:`track_span_m`): a handover or
#: a placement is a reach of tens of centimetres (0.2-0.6 m).
MIN_DEMONSTRATION_SPAN_M = 0.02


def track_span_m(positions) -> float | None:
    """How far a track ``(n, 3)`` (m, NaN rows missing) travels: the largest axis's spread
    between the 1st and 99th percentiles of its samples (m; None with fewer than 2)."""
    positions = np.asarray(positions, dtype=float)
    valid = positions[np.isfinite(positions).all(axis=1)]
    if valid.shape[0] < 2:
        return None
    return float(np.max(np.ptp(np.percentile(valid, [1.0, 99.0], axis=0), axis=0)))
