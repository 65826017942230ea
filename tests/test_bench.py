"""``resonance bench``'s own parts: where a result was measured, the soak's memory growth, and
input refused before any work (the benchmarks themselves run in test_cli_dynamics.py,
test_cli_intent.py and test_live.py)."""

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
    assert err == ["resonance bench gmr: error: need 0 < single queries (20) <= batched "
                   "queries (10)"]


def test_a_soak_shorter_than_a_minute_reports_no_growth_after_it(monkeypatch):
    """A soak of 0.3 min reported 'growth after the first minute +0.0 MB': with no memory
    sample after 60 s it took the growth over the whole session instead."""
    import time

    import sim.bench.live
    import sim.commands.live

    class NoWatch:
        cpus = [0]

        def stop(self):
            return []

    def session(*_, **__):
        time.sleep(0.2)
        return {"session_start_lsl_s": 0.0, "missed_ticks": []}

    monkeypatch.setattr(sim.bench.live, "MEMORY_PERIOD_S", 0.02)
    monkeypatch.setattr(sim.bench.live, "StallWatch", NoWatch)
    monkeypatch.setattr(sim.commands.live, "start_human", lambda *_: None)
    monkeypatch.setattr(sim.commands.live, "stop_child", lambda *_: None)
    monkeypatch.setattr(sim.commands.live, "run_session", session)
    report = sim.bench.live.run_live_benchmark(None, 0.2, 240.0, memory=True)
    memory = report["memory_mb"]
    assert len(memory["samples"]) >= 2 and memory["max"] > 0
    assert memory["growth_after_first_minute"] is None


def test_memory_growth_counts_from_the_first_minute_on():
    from sim.bench.live import memory_growth_mb
    from sim.commands.bench import _memory_line

    assert memory_growth_mb([[10.0, 100.0], [60.0, 120.0], [70.0, 120.5]]) == 0.5
    assert memory_growth_mb([[10.0, 100.0], [50.0, 130.0]]) is None
    assert memory_growth_mb([[65.0, 100.0]]) is None
    assert "too short" in _memory_line({"samples": [], "growth_after_first_minute": None,
                                        "max": None})
    assert _memory_line({"samples": [[60.0, 1.0], [70.0, 2.0]],
                         "growth_after_first_minute": 1.0, "max": 2.0}) == (
        "resident memory: max 2.0 MB, growth after the first minute +1.0 MB")


def test_the_stall_watchers_outlive_a_ctrl_c_and_one_killed_costs_nothing_else():
    """A Ctrl-C reaches the whole process group: each watcher died with a traceback, and the
    benchmark with an EOFError reading its stalls (no report, exit 1)."""
    import os
    import signal
    import time

    from sim.bench.stalls import StallWatch

    watch = StallWatch(cpus=[0, 0])
    (first, _), (second, _) = watch._watchers
    os.kill(first.pid, signal.SIGINT)
    os.kill(second.pid, signal.SIGKILL)
    time.sleep(0.2)
    assert first.is_alive()
    assert isinstance(watch.stop(timeout_s=5.0), list)
    assert not first.is_alive() and not second.is_alive()


def test_an_interrupted_live_benchmark_says_how_long_it_ran():
    from sim.commands.bench import _length

    assert _length({"ended": "duration", "duration_s": 60.0, "first_sample_s": 1.0},
                   60.0) == "60 s"
    assert _length({"ended": "interrupted", "duration_s": 10.56, "first_sample_s": 1.0},
                   60.0) == "60 s, interrupted after 10.6 s,"
    # As the session's report has it without a sample (sim.commands.live).
    assert _length({"ended": "interrupted", "duration_s": 0.0, "first_sample_s": None},
                   60.0) == "60 s, interrupted before its first sample,"
