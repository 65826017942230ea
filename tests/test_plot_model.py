"""Model figures: the marginal and ellipse helpers, PNG files written headless, and the
``resonance plot MODEL`` command's success and error paths."""

from __future__ import annotations

import numpy as np
import pytest

from dynamics.gmm import GMMParams
from intent.bundle import save_handover_model
from intent.training import TrainingOptions, train_handover_model
from sim.cli import main
from sim.data.recordings import read_dataset, write_dataset
from sim.data.synthetic.generate import synthesize_dataset
from sim.plots.model import ellipse, marginal_gmm, plot_model

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
MODEL_FIGURES = {"leader_models.png", "coupling.png", "llr.png"}
DATASET_FIGURES = {"demonstrations.png", "speed_profiles.png", "top_view.png"}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A small dataset and a quickly trained model (5-10 s): one dyad x 2 trials per label,
    K = 2 for every DS and 3 coupling components (one subject: no held-out calibration)."""
    trials, _, metadata = synthesize_dataset(11, n_dyads=1, trials_per_label=2)
    root = tmp_path_factory.mktemp("plot_model")
    dataset_dir = write_dataset(root / "dataset", trials, metadata)
    dataset = read_dataset(dataset_dir)
    model, _ = train_handover_model(
        dataset.trials, np.random.default_rng(0),
        TrainingOptions(n_components=2, coupling_components=3))
    return dataset_dir, dataset, model, save_handover_model(root / "model.npz", model)


def _random_gmm(rng, n_components=3, n_dims=4) -> GMMParams:
    factors = rng.normal(size=(n_components, n_dims, n_dims))
    covariances = factors @ factors.transpose(0, 2, 1) + 0.1 * np.eye(n_dims)
    return GMMParams(rng.dirichlet(np.ones(n_components)),
                     rng.normal(size=(n_components, n_dims)), covariances)


def test_marginal_keeps_the_rows_and_columns_of_the_kept_dimensions(rng):
    params = _random_gmm(rng)
    marginal = marginal_gmm(params, [3, 1], offset=[10.0, -1.0])
    np.testing.assert_array_equal(marginal.priors, params.priors)
    np.testing.assert_allclose(marginal.means, params.means[:, [3, 1]] + [10.0, -1.0])
    for k in range(params.n_components):
        expected = [[params.covariances[k, 3, 3], params.covariances[k, 3, 1]],
                    [params.covariances[k, 1, 3], params.covariances[k, 1, 1]]]
        np.testing.assert_allclose(marginal.covariances[k], expected)


@pytest.mark.parametrize("radius", [1.0, 2.0])
def test_ellipse_points_lie_at_the_mahalanobis_radius(rng, radius):
    factor = rng.normal(size=(2, 2))
    covariance = factor @ factor.T + 0.05 * np.eye(2)
    mean = rng.normal(size=2)
    path = ellipse(mean, covariance, radius, n_points=50)
    offsets = path - mean
    distance2 = np.einsum("ni,ij,nj->n", offsets, np.linalg.inv(covariance), offsets)
    np.testing.assert_allclose(distance2, radius**2, rtol=1e-10)
    np.testing.assert_allclose(path[0], path[-1])
    # The path goes once around the mean: the angles sweep 2 pi.
    angles = np.unwrap(np.arctan2(offsets[:, 1], offsets[:, 0]))
    assert abs(abs(angles[-1] - angles[0]) - 2.0 * np.pi) < 1e-9


def test_plot_model_writes_the_three_figures(trained, tmp_path):
    _, dataset, model, _ = trained
    written = plot_model(model, dataset, tmp_path / "figs")
    assert [path.name for path in written] == ["leader_models.png", "coupling.png", "llr.png"]
    for path in written:
        data = path.read_bytes()
        assert data.startswith(PNG_SIGNATURE) and len(data) > 20_000


def test_a_paper_coupling_model_draws_the_papers_figure_4(trained, tmp_path):
    from dynamics.cds import ProximityHeight
    from sim.plots.model import _coupling_rows

    _, dataset, _, _ = trained
    model, _ = train_handover_model(
        dataset.trials, np.random.default_rng(0),
        TrainingOptions(n_components=2, coupling_components=3, coupling="paper"))
    handovers = dataset.with_label("handover")
    demos, psi_path = _coupling_rows(model, handovers)
    # Rows [proximity, height, x_F]: Psi of the leader's filtered hand about the handover
    # point and the smoothed follower, as trained; the mean Psi path runs inside them.
    assert {demo.shape[1] for demo in demos} == {5} and psi_path.shape == (100, 2)
    data = np.vstack(demos)
    assert np.all(psi_path >= data[:, :2].min(axis=0)) and np.all(
        psi_path <= data[:, :2].max(axis=0))
    assert np.all(data[:, 0] >= 0.0) and isinstance(model.cds.psi, ProximityHeight)
    written = plot_model(model, dataset, tmp_path / "figs")
    assert written[1].name == "coupling.png"
    assert written[1].read_bytes().startswith(PNG_SIGNATURE)


def test_cli_plot_with_a_model_draws_dataset_and_model_figures(trained, tmp_path, capsys):
    dataset_dir, _, _, model_path = trained
    out = tmp_path / "figs"
    assert main(["plot", str(model_path), "--dataset", str(dataset_dir), "-o", str(out)]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert {path.name for path in out.iterdir()} == DATASET_FIGURES | MODEL_FIGURES
    assert sorted(printed) == sorted(str(out / name) for name in DATASET_FIGURES | MODEL_FIGURES)


@pytest.mark.parametrize("case", ["no follower", "place only"])
def test_cli_plot_without_a_handover_follower_leaves_the_coupling_out(trained, tmp_path,
                                                                        capsys, case):
    # A human-robot recording (no follower wrist) or placements alone: the coupling figure
    # was a ValueError traceback (vstack of no demonstrations), exit 1.
    from sim.data.recordings import Trial

    _, dataset, _, model_path = trained
    trials = ([Trial(t.trial_id, t.label, t.subject, t.t, t.leader) for t in dataset.trials]
              if case == "no follower" else list(dataset.with_label("place")))
    data = write_dataset(tmp_path / "data", trials, dataset.metadata)
    out = tmp_path / "figs"
    out.mkdir()
    (out / "coupling.png").write_bytes(PNG_SIGNATURE)  # an earlier run's, of another dataset
    assert main(["plot", str(model_path), "--dataset", str(data), "-o", str(out)]) == 0
    printed = capsys.readouterr()
    assert {path.name for path in out.iterdir()} == (
        DATASET_FIGURES | MODEL_FIGURES) - {"coupling.png"}
    assert ("coupling.png left out: the dataset has no handover trial with follower data to "
            "draw the coupling over (the earlier coupling.png removed)") in printed.err


def test_cli_plot_with_a_corrupt_model_exits_2_in_one_line(trained, tmp_path, capsys):
    dataset_dir = trained[0]
    corrupt = tmp_path / "model.npz"
    corrupt.write_bytes(b"PK\x03\x04 not really a zip archive")
    code = main(["plot", str(corrupt), "--dataset", str(dataset_dir), "-o",
                 str(tmp_path / "figs")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert err.startswith("resonance plot: error:") and str(corrupt) in err
    assert not (tmp_path / "figs").exists()
