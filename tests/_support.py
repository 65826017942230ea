"""Helpers shared by the tests (plain functions; fixtures live in conftest.py)."""

import os
import time

import numpy as np

from intent.training import TrainingOptions

#: The shipped dataset's demo split: these dyads are held out of every model trained here.
TEST_SUBJECTS = ["dyad07", "dyad08"]
#: Small K everywhere: a model in a few seconds.
SMALL = TrainingOptions(n_components=2, coupling_components=3, calibration_folds=2)


def random_spd(rng, n_dims, scale=1.0):
    """A well-conditioned SPD matrix ``(n_dims, n_dims)``."""
    M = rng.standard_normal((n_dims, n_dims))
    return scale * (M @ M.T / n_dims + 0.5 * np.eye(n_dims))


def random_gmm(rng, n_components, n_dims, spread=2.0):
    """A random well-conditioned ``GMMParams`` (means ~ N(0, spread^2))."""
    from dynamics.gmm import GMMParams

    priors = rng.uniform(0.2, 1.0, n_components)
    return GMMParams(priors / priors.sum(), rng.normal(0, spread, (n_components, n_dims)),
                     np.stack([random_spd(rng, n_dims) for _ in range(n_components)]))


def linear_seds(attractor, n_dims=3, rate=2.0):
    """A one-component SEDS model ``xdot = -rate (x - attractor)``."""
    from dynamics.seds import SEDSParams

    eye = np.eye(n_dims)
    return SEDSParams(priors=np.ones(1), means=np.zeros((1, n_dims)),
                      covariances=0.1 * eye[None], A=-rate * eye[None],
                      velocity_covariances=0.01 * eye[None], attractor=attractor)


def shipped_slice(root, subjects, per_label):
    """Write the first ``per_label`` handover and place trials of each of ``subjects`` of the
    shipped dataset to ``root``; returns ``root``."""
    from sim.commands.demo import SHIPPED_DATASET
    from sim.data.recordings import read_dataset, write_dataset

    dataset = read_dataset(SHIPPED_DATASET)
    keep = []
    for subject in subjects:
        for label in ("handover", "place"):
            keep += [tr for tr in dataset.with_label(label) if tr.subject == subject][:per_label]
    write_dataset(root, keep, dataset.metadata)
    return root


def stream_name(tag: str) -> str:
    """A stream name no other test run on this machine uses at the same time."""
    return f"test-{tag}-{os.getpid()}-{time.monotonic_ns() % 10**6}"


def wait_until(condition, timeout_s: float) -> bool:
    """Poll ``condition()`` every 10 ms until it holds (True) or ``timeout_s`` passes (False)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def on_deadlines(rate_hz: float, n_samples: int | None = None, stop=None):
    """Yield ``k`` = 0, 1, ... each at its deadline ``t0 + k / rate_hz`` (s, this machine's
    monotonic clock, ``t0`` when the first is asked for; a deadline passed yields at once),
    ``n_samples`` of them or until ``stop()`` holds: a test's sender pushing at ``rate_hz``.
    A sleep of ``1 / rate_hz`` after each push sends slower, by the push's own time and the
    sleep's overshoot, and under load by more than the receiver's 25 % (75 Hz of a declared
    100 Hz, a ``rate mismatch`` rightly reported)."""
    t0 = time.monotonic()
    k = 0
    while (n_samples is None or k < n_samples) and (stop is None or not stop()):
        remaining = t0 + k / rate_hz - time.monotonic()
        if remaining > 0.0:
            time.sleep(remaining)
        yield k
        k += 1


def drop_connection_once(receiver) -> None:
    """Make the next ``pull_sample`` of ``receiver``'s inlet raise ``LostError`` once, as a
    connection dropped while its sender goes on; the pulls after it are the inlet's own."""
    from sim.live.lsl import pylsl

    pull, lost = receiver.inlet.pull_sample, []

    def hiccup(timeout=0.0):
        if not lost:
            lost.append(True)
            raise pylsl.util.LostError("connection dropped")
        return pull(timeout=timeout)

    receiver.inlet.pull_sample = hiccup
