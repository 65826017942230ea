"""GMR speed against the ``gmr`` package (A. Fabisch) on the same model.

The model: a K = 7 GMM over 4 dimensions (2 in, 2 out) fitted by our EM to a noisy 2-D spiral and
its tangent, so that components overlap as in a learned DS. Both libraries get the same
parameters; the means they return must agree to 1e-9.
"""

from __future__ import annotations

import time
from importlib import metadata

import numpy as np

from dynamics.errors import MotorResonanceError
from dynamics.gmm import GMMParams, fit_gmm
from dynamics.gmr import gmr_conditioner, gmr_mean, gmr_mean_one

__all__ = ["benchmark_model", "run_gmr_benchmark", "AGREEMENT_TOL"]

AGREEMENT_TOL = 1e-9
IN_IDX, OUT_IDX = (0, 1), (2, 3)


def benchmark_model(rng: np.random.Generator, n_components: int = 7) -> GMMParams:
    """A K-component GMM over ``[x (2), xdot (2)]`` of a spiral; deterministic given ``rng``."""
    t = np.sort(rng.uniform(0.0, 3.0 * np.pi, 3000))
    x = np.stack([t * np.cos(t), t * np.sin(t)], axis=1)
    v = np.stack([np.cos(t) - t * np.sin(t), np.sin(t) + t * np.cos(t)], axis=1)
    data = np.hstack([x, v]) + 0.05 * rng.standard_normal((t.size, 4))
    params, _ = fit_gmm(data, n_components, rng)
    return params


def _best_time(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def run_gmr_benchmark(n_batch: int = 100_000, n_single: int = 2_000, repeats: int = 5,
                      seed: int = 0) -> dict:
    """Time both libraries; returns seconds per batch / microseconds per single query.

    Timings are the best of ``repeats`` runs (the least disturbed by other processes). Our
    batched time includes building the conditioner, as ``gmr.GMM.predict`` conditions on every
    call; the single-query path uses a conditioner built once, as the live loop does.
    """
    # Refused before any work: the single queries are the batch's first ones.
    if not 0 < n_single <= n_batch:
        raise MotorResonanceError(f"need 0 < single queries ({n_single}) <= batched queries "
                                  f"({n_batch})")
    try:
        import gmr
    except ImportError:
        raise MotorResonanceError("the GMR benchmark needs the bench extra: "
                                  "pip install 'motor-resonance[bench]'") from None
    rng = np.random.default_rng(seed)
    params = benchmark_model(rng)
    peer = gmr.GMM(n_components=params.n_components, priors=np.array(params.priors),
                   means=np.array(params.means), covariances=np.array(params.covariances))
    queries = rng.uniform(-9.0, 9.0, size=(n_batch, 2))
    ours = gmr_mean(gmr_conditioner(params, IN_IDX, OUT_IDX), queries)
    theirs = peer.predict(np.array(IN_IDX), queries)
    max_diff = float(np.abs(ours - theirs).max())
    batch_ours = _best_time(lambda: gmr_mean(gmr_conditioner(params, IN_IDX, OUT_IDX), queries),
                            repeats)
    batch_theirs = _best_time(lambda: peer.predict(np.array(IN_IDX), queries), repeats)
    cond = gmr_conditioner(params, IN_IDX, OUT_IDX)
    singles = queries[:n_single]
    one_ours = _best_time(lambda: [gmr_mean_one(cond, q) for q in singles], repeats)
    one_theirs = _best_time(lambda: [peer.predict(np.array(IN_IDX), q[None]) for q in singles],
                            repeats)
    single_diff = float(max(np.abs(gmr_mean_one(cond, q) - theirs[i]).max()
                            for i, q in enumerate(singles[:100])))
    return {
        "model": {"n_components": params.n_components, "n_in": 2, "n_out": 2},
        "gmr_version": metadata.version("gmr"),
        "batch": {"n_queries": n_batch, "ours_s": batch_ours, "gmr_s": batch_theirs,
                  "speedup": batch_theirs / batch_ours},
        "single": {"n_queries": n_single, "ours_us": 1e6 * one_ours / n_single,
                   "gmr_us": 1e6 * one_theirs / n_single, "speedup": one_theirs / one_ours},
        "max_abs_difference": max(max_diff, single_diff),
        "agree": max(max_diff, single_diff) <= AGREEMENT_TOL,
    }
