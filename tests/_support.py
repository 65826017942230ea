"""Helpers shared by the tests (plain functions; fixtures live in conftest.py)."""

import numpy as np


def random_spd(rng, n_dims, scale=1.0):
    """A well-conditioned SPD matrix ``(n_dims, n_dims)``."""
    M = rng.standard_normal((n_dims, n_dims))
    return scale * (M @ M.T / n_dims + 0.5 * np.eye(n_dims))
