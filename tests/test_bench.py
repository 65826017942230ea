"""``resonance bench``'s own parts: where a result was measured, and input refused before any
work (the benchmarks themselves run in test_cli_dynamics.py, test_cli_intent.py and
test_live.py)."""

import json

import pytest

from sim.cli import main


def test_a_bench_says_where_it_was_measured(tmp_path, capsys):
    pytest.importorskip("gmr")
    from importlib import metadata

    out = tmp_path / "gmr.json"
    assert main(["bench", "gmr", "--queries", "500", "--single-queries", "5",
                 "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    machine = json.loads(out.read_text())["machine"]
    assert set(machine) == {"cpu", "cores", "usable_cores", "load_average", "platform",
                            "python", "numpy", "motor_resonance"}
    assert machine["cores"] >= machine["usable_cores"] >= 1 and len(machine["load_average"]) == 3
    line = next(line for line in printed.splitlines() if line.startswith("measured on: "))
    assert machine["cpu"] in line and f"numpy {machine['numpy']}" in line
    # The peer named by the version installed, not a fixed "gmr 2.0".
    assert f"gmr {metadata.version('gmr')}" in printed.splitlines()[1]


def test_machine_line_without_a_load_average():
    from sim.bench.machine import machine_line

    line = machine_line({"cpu": "a CPU", "cores": 4, "usable_cores": 1, "load_average": None,
                         "platform": "an OS", "python": "3.x", "numpy": "2.x",
                         "motor_resonance": "unknown"})
    assert line.startswith("measured on: a CPU, 4 cores (1 usable), no load average; an OS")


def test_gmr_single_queries_beyond_the_batch_refused_before_any_work(monkeypatch, capsys):
    import sim.bench.gmr

    def no_work(*_):
        raise AssertionError("the benchmark's model was fitted before the check")

    monkeypatch.setattr(sim.bench.gmr, "benchmark_model", no_work)
    assert main(["bench", "gmr", "--queries", "10", "--single-queries", "20"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["resonance bench: error: need 0 < single queries (20) <= batched queries (10)"]
