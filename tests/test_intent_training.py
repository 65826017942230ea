"""intent.training: the same model whichever executor runs the fits."""

import numpy as np
import pytest

from intent.training import TrainingOptions, train_handover_model
from sim.commands.demo import SHIPPED_DATASET
from sim.commands.workers import worker_pool
from sim.data.recordings import read_dataset

# K by BIC (one candidate: the path, not the choice, is under test), two calibration folds.
SMALL = TrainingOptions(bic_candidates=(2,), coupling_components=2, calibration_folds=2)


def _model_arrays(model) -> dict:
    """Every learned number of a bundle, by name."""
    arrays = {}
    for name, ds in (("leader_handover", model.leader_handover.ds),
                     ("leader_place", model.leader_place.ds), ("follower", model.cds.slave)):
        for field in ("priors", "means", "covariances", "A", "velocity_covariances",
                      "attractor"):
            arrays[f"{name}/{field}"] = getattr(ds, field)
    for field in ("priors", "means", "covariances"):
        arrays[f"coupling/{field}"] = getattr(model.coupling_gmm, field)
    for config in (model.kalman, model.recognizer, model.gate):
        for field in config.__dataclass_fields__:
            arrays[f"{type(config).__name__}/{field}"] = np.asarray(getattr(config, field))
    arrays["alpha"] = np.asarray(model.cds.alpha)
    return arrays


@pytest.fixture(scope="module")
def subset():
    dataset = read_dataset(SHIPPED_DATASET)
    return [tr for tr in dataset.trials if tr.subject in ("dyad01", "dyad05")]


def test_a_process_pool_trains_the_same_model_bit_for_bit(subset):
    inline, summary = train_handover_model(subset, np.random.default_rng(4), SMALL)
    with worker_pool(2) as pool:
        pooled, _ = train_handover_model(subset, np.random.default_rng(4), SMALL,
                                         executor=pool)
    expected, actual = _model_arrays(inline), _model_arrays(pooled)
    assert expected.keys() == actual.keys()
    for name, value in expected.items():
        np.testing.assert_array_equal(actual[name], value, err_msg=name)
    # BIC chose K among the candidates, and every stage was timed.
    assert {m["K"] for m in summary["models"].values()} == {2}
    assert list(summary["stages_s"]) == [
        "Kalman noise model", "filtering and RTS smoothing", "DS models: K by BIC",
        "coupling GMM", "SEDS fits", "coupling gain", "calibration on held-out subjects"]
    assert sum(summary["stages_s"].values()) <= summary["total_s"]
