"""What one step of the follower pipeline costs (``resonance bench pipeline``, and ours beside
the recognition peers in ``resonance bench peers``)."""

from __future__ import annotations

import time

import numpy as np

from intent.pipeline import pipeline_initial_state, pipeline_step

__all__ = ["step_times_us"]


def step_times_us(model, trial) -> np.ndarray:
    """The time (us) of each pipeline step, ``(n_steps,)``, streaming ``trial``'s leader
    through ``model``'s pipeline from a fresh state, the follower at its attractor."""
    state, follower, times_ns = pipeline_initial_state(), model.cds.slave.attractor, []
    for t, sample in zip(trial.t, trial.leader, strict=True):
        sample = sample if np.all(np.isfinite(sample)) else None
        start = time.perf_counter_ns()
        state, _ = pipeline_step(model, state, float(t), sample, follower)
        times_ns.append(time.perf_counter_ns() - start)
    return np.array(times_ns) / 1e3
