"""Dataset figures: PNG files written headless, and the ``resonance plot`` command's errors."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from sim.cli import main
from sim.data.recordings import Dataset, write_dataset
from sim.data.synthetic.generate import synthesize_dataset
from sim.plots.dataset import handover_point

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    trials, _, metadata = synthesize_dataset(11, n_dyads=2, trials_per_label=2)
    return write_dataset(tmp_path_factory.mktemp("small"), trials, metadata)


def test_plot_writes_the_dataset_figures(small_dataset, tmp_path, capsys):
    assert main(["plot", "--dataset", str(small_dataset), "-o", str(tmp_path / "figs")]) == 0
    names = {"demonstrations.png", "speed_profiles.png", "top_view.png"}
    assert {path.name for path in (tmp_path / "figs").iterdir()} == names
    for name in names:
        data = (tmp_path / "figs" / name).read_bytes()
        assert data.startswith(PNG_SIGNATURE) and len(data) > 20_000
    assert len(capsys.readouterr().out.splitlines()) == 3


def test_handover_point_is_where_the_wrists_meet(tmp_path):
    trials, truth, _ = synthesize_dataset(5, n_dyads=1, trials_per_label=3)
    point = handover_point(Dataset(tuple(trials)))
    leader_end = np.mean([row.leader_end for trial, row in zip(trials, truth, strict=True)
                          if trial.label == "handover"], axis=0)
    # Midway between the wrists: one grip offset (about 6 cm) beyond the leader's wrist.
    assert 0.03 < point[1] - leader_end[1] < 0.09
    assert np.linalg.norm(point[[0, 2]] - leader_end[[0, 2]]) < 0.02
    placements = Dataset(tuple(trial for trial in trials if trial.label == "place"))
    place_end = np.mean([row.leader_end for trial, row in zip(trials, truth, strict=True)
                         if trial.label == "place"], axis=0)
    np.testing.assert_allclose(handover_point(placements), place_end, atol=0.01)


def test_plot_with_a_missing_model_fails_in_one_line_before_drawing(small_dataset, tmp_path,
                                                                    capsys):
    missing = tmp_path / "model.npz"
    code = main(["plot", str(missing), "--dataset", str(small_dataset), "-o",
                 str(tmp_path / "figs")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert f"{missing}: no such model file" in err
    assert not (tmp_path / "figs").exists()


def test_cli_reports_a_bad_dataset_in_one_line_with_exit_code_2(tmp_path, capsys):
    (tmp_path / "bad" / "trials").mkdir(parents=True)
    (tmp_path / "bad" / "trials" / "a.csv").write_text("t,leader_x,leader_y,leader_z\n"
                                                       "0,0.1,oops,0.9\n")
    (tmp_path / "bad" / "manifest.csv").write_text("trial_id,label,subject,file\n"
                                                   "a,place,s1,trials/a.csv\n")
    code = main(["plot", "--dataset", str(tmp_path / "bad"), "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "a.csv, line 2, field 'leader_y': not a number: 'oops'" in err


def test_matplotlib_is_loaded_only_by_the_plotting_module():
    code = ("import sys, sim.data.recordings, sim.data.stats, sim.data.synthetic, sim.cli; "
            "import sim.data.importers.kth, sim.data.importers.motive; "
            "print(any(name.startswith('matplotlib') for name in sys.modules))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True)
    assert result.stdout.strip() == "False"


def test_the_top_view_names_its_y_axis_as_the_frame_has_it():
    """The top view labelled y "leader toward follower" for a dataset imported with
    --no-align too, whose y is the source's own axis."""
    from sim.plots.dataset import top_view_ylabel

    trials, _, metadata = synthesize_dataset(5, n_dyads=1, trials_per_label=1)
    assert top_view_ylabel(Dataset(tuple(trials), metadata)) == "y (m): leader toward follower"
    unaligned = {**metadata, "frame": {"aligned": False}}
    assert "not aligned" in top_view_ylabel(Dataset(tuple(trials), unaligned))
