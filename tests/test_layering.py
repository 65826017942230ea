"""Imports point down: dynamics and intent never load the simulation-side libraries."""

import subprocess
import sys

SIM_SIDE = ("pybullet", "rerun", "pylsl", "matplotlib", "sim")


def test_dynamics_and_intent_load_no_sim_side_module():
    code = (
        "import sys, dynamics, intent\n"
        "import dynamics.gmm, dynamics.gmr, dynamics.seds, dynamics.ds, dynamics.cds\n"
        "import dynamics.metrics, dynamics.modelfile\n"
        "import intent.kalman, intent.recognizer, intent.gate, intent.bundle, intent.pipeline\n"
        "import intent.training\n"
        f"bad = [m for m in sys.modules if m.split('.')[0] in {SIM_SIDE!r}]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == ""


def test_datasets_is_not_a_package():
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[1]
    assert not (root / "datasets" / "__init__.py").exists()


def test_the_data_side_and_the_command_line_load_no_robot_tracer_or_plotting():
    code = (
        "import sys, sim.cli, sim.data.recordings, sim.data.stats, sim.replay.evaluation\n"
        "sim.cli.build_parser()\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('pybullet', 'rerun', 'pylsl', "
        "'matplotlib')]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == ""
