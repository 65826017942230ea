"""A fuzzed command line (issue 14): every ``resonance`` sub-command driven with generated
argument lists over generated files, good and bad. Whatever the arguments: exit code 0 or 2,
never a traceback, and no file written, changed or removed outside the output folder.

Run in-process (``sim.cli.main``) with the working directory a fresh folder whose ``out/`` is
where every output path points (a default output, ``demo``'s ``out/demo``, lands there too).
Sub-commands that run for long when their arguments are good are fuzzed on their
argument-parsing and input-validation paths only: each of their argument lists carries one
defect the command checks before any work (an unknown option, a value of the wrong type, an
input that is missing or not what it should be, an output path that is a folder where a file
is wanted or the reverse): ``demo``, ``train``, ``evaluate`` and ``cv`` (trainings of
seconds to minutes), ``plot`` (seconds of figures), ``bench`` (benchmarks of seconds to
minutes; ``live`` and ``soak`` start a publisher process, ``peers`` fits them), ``replay``
of a dataset or with ``--sim`` (seconds of PyBullet). The others run for real on small
inputs: ``dataset`` (stats, synth, import motive and kth), ``export-cds``, ``replay`` of trial
files, ``bench pipeline``,
``live`` (on a stream no one publishes, with a timeout of at most 0.3 s) and ``human``
(a 10-sample trial on a stream name of its own; ``--loop`` and ``--synthetic``, which publish
for seconds or forever, only with a defect). ``live --human`` (a child process publishing in
real time) is left to test_live.py.
"""

from __future__ import annotations

import contextlib
import io
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _support import shipped_slice
from hypothesis import given, settings
from hypothesis import strategies as st
from test_importers import KTH_SOURCE, _copy_kth, motive_export, motive_tracks

from intent.bundle import save_handover_model
from sim.cli import main

ROOT = Path(__file__).resolve().parents[1]
#: A run longer than this (s) is a failure: every fuzzed run is meant to be short.
RUN_BUDGET_S = 60
_CI_EXAMPLES = 60
_SCALE = settings().max_examples / _CI_EXAMPLES


class _TooLong(BaseException):
    pass


def _alarm(signum, frame):
    raise _TooLong


@pytest.fixture(scope="module")
def workspace(tmp_path_factory, small_model):
    """``in/``: the files the fuzz draws from; ``out/``: where outputs go."""
    root = tmp_path_factory.mktemp("fuzz")
    inputs = root / "in"
    inputs.mkdir()
    rng = np.random.default_rng(11)
    data = shipped_slice(inputs / "data", ["dyad01", "dyad02"], 1)
    trial = next((data / "trials").iterdir())
    short = inputs / "short.csv"
    short.write_text("\n".join(trial.read_text().splitlines()[:11]) + "\n")
    save_handover_model(inputs / "model.npz", small_model)
    good = (inputs / "model.npz").read_bytes()
    files = {
        "random.bin": rng.bytes(2048), "empty.csv": b"", "text.txt": b"just text\n",
        "truncated.npz": good[:len(good) // 2], "pickle.npz": b"\x80\x04K\x01.",
        "latin1.csv": "t,leader_x,leader_y,leader_z\n0,\xe9,0,0\n".encode("latin-1"),
        "frame.json": b'{"root2task": {"rotation_xyzw": [0, 0, 0, 1], "translation_m": '
                      b'[0.1, 0.0, 0.0]}, "capture2task": {"rotation_xyzw": [0, 0, 0, 1], '
                      b'"translation_m": [0, 0, 0]}}',
        "frame-bad.json": b'{"root2task": {"rotation_xyzw": [1, 1, 1, 1]}}',
        "list.json": b"[1, 2, 3]",
    }
    for name, content in files.items():
        (inputs / name).write_bytes(content)
    bad = inputs / "bad-data"
    (bad / "trials").mkdir(parents=True)
    (bad / "trials" / "a.csv").write_bytes(rng.bytes(500))
    (bad / "manifest.csv").write_text("trial_id,label,subject,file\na,place,s,trials/a.csv\n"
                                      "b,place,s,../data/trials/" + trial.name + "\n")
    (inputs / "empty-dir").mkdir()
    motive = motive_export(inputs / "take.csv", *motive_tracks())
    (inputs / "take-cut.csv").write_bytes(motive.read_bytes()[:-30])
    if KTH_SOURCE.is_dir():
        _copy_kth(KTH_SOURCE, inputs / "kth" / "h1")
    (root / "out").mkdir()
    return root


def _snapshot(root: Path) -> dict:
    """Every file (size and modification time) and folder (its existence) under ``root``."""
    return {str(p.relative_to(root)): ("dir" if p.is_dir() and not p.is_symlink()
                                       else (p.lstat().st_size, p.lstat().st_mtime_ns))
            for p in root.rglob("*")}


# --- Argument lists -------------------------------------------------------------------------

NUMBERS = ["1", "0", "2", "-1", "0.05", "0.3", "3.5", "nan", "inf", "-inf", "1e400", "abc", "",
           "1e9", "-0", "0x10"]
WORDS = ["dyad01", "dyad02", "nobody", "", "../x", "δ", "--", "-o", "LeaderWrist",
         "FollowerWrist", "handover", "place", "a b"]
DEFECTS = ["--bogus", "option", "type", "missing", "not-a-dataset", "folder-for-file",
           "file-for-folder"]

_GOOD_MODEL, _BAD_MODELS = "in/model.npz", ["in/random.bin", "in/truncated.npz",
                                             "in/pickle.npz", "in/text.txt", "in/nope.npz",
                                             "in/empty-dir"]
_DATASETS = ["in/data", "in/bad-data", "in/empty-dir", "in/nope", "in/random.bin"]
_TRIALS = ["in/short.csv", "in/empty.csv", "in/latin1.csv", "in/random.bin", "in/nope.csv",
           "in/data"]
_NAMES = ["LeaderWrist", "FollowerWrist", "Wrist", "", "-o", "δ", "Unlabeled 1000"]
_FRAMES = ["in/frame.json", "in/frame-bad.json", "in/list.json", "in/random.bin", "in/nope.json"]


def _out(draw, kind, valid):
    """An output path under ``out/``: a fresh one, or one that exists as the other kind."""
    name = draw(st.sampled_from(["a", "b.json", "c.rrd", "d/e", "f.npz", "g.csv"]))
    how = "fresh" if valid else draw(st.sampled_from(["fresh", "collide"]))
    return f"out/{name}", how, kind


def _maybe(draw, *tokens):
    return list(tokens) if draw(st.booleans()) else []


COMMANDS = ["dataset stats", "dataset synth", "dataset import motive", "dataset import kth",
            "export-cds", "replay", "bench pipeline", "live", "human", "train", "evaluate",
            "cv", "demo", "plot", "bench lasa", "bench gmr", "bench ik", "bench live",
            "bench soak", "bench peers"]


@st.composite
def command_lines(draw, command):
    """``(argv, defect, outputs)`` for ``command``: a ``defect`` (see :func:`_with_defect`)
    for the commands that run long; ``outputs`` lists ``(path, fresh|collide, file|dir)`` to
    set up. Half the lines are drawn meant to be valid (each value most often the first,
    good, one of its list), half from anything."""
    valid = draw(st.booleans())

    def pick(values):
        if valid and draw(st.integers(0, 3)):
            return values[0]
        return draw(st.sampled_from(values))

    model = lambda: pick([_GOOD_MODEL] + _BAD_MODELS)  # noqa: E731
    _number = lambda draw: pick(NUMBERS)  # noqa: E731
    outputs = []

    def out(kind):
        path, how, kind = _out(draw, kind, valid)
        outputs.append((path, how, kind))
        return path

    argv, heavy = command.split(), False
    if command == "dataset stats":
        argv += [pick(_DATASETS)] + _maybe(draw, "--json", out("file"))
    elif command == "dataset synth":
        argv += [out("dir"), "--dyads", pick(["1", "2", "0", "-1", "abc"]),
                 "--trials-per-label", pick(["1", "0", "x"])] + _maybe(draw, "--seed",
                                                                        _number(draw))
    elif command == "dataset import motive":
        argv += [pick(["in/take.csv", "in/take-cut.csv", "in/random.bin", "in/latin1.csv",
                       "in/nope.csv"]), "-o", out("dir"), "--leader", pick(_NAMES),
                 "--label", pick(["handover", "place", "give"])]
        argv += _maybe(draw, "--follower", pick(_NAMES[1:] + _NAMES[:1]))
        argv += _maybe(draw, "--no-align")
        argv += _maybe(draw, "--up", pick(["y", "z", "x"])) + _maybe(draw, "--subject",
                                                                     pick(WORDS))
        argv += _maybe(draw, "--append")
    elif command == "dataset import kth":
        argv += [pick(["in/kth", "in/empty-dir", "in/nope", "in/random.bin"]), "-o",
                 out("dir")] + _maybe(draw, "--subject", pick(WORDS))
        argv += _maybe(draw, "--whole")
    elif command == "export-cds":
        argv += [model(), "-o", out("dir")]
    elif command == "replay":
        if draw(st.booleans()):
            argv += [model()] + draw(st.lists(st.sampled_from(_TRIALS[:5]), min_size=1,
                                              max_size=2))
        else:
            argv += [model(), pick(["in/data", "in/short.csv"]), "--sim"]
            heavy = True
        argv += (["--label", pick(["handover", "place", "x"])] if valid
                 else _maybe(draw, "--label", pick(["handover", "place", "x"])))
        argv += _maybe(draw, "--frame", pick(_FRAMES)) + _maybe(draw, "--seed", _number(draw))
        argv += _maybe(draw, "--json", out("file")) + _maybe(draw, "--trace", out("file"))
        argv += _maybe(draw, "--subjects", pick(WORDS))
    elif command == "bench pipeline":
        # Without --dataset: the shipped dataset, 5 s.
        argv += ["--model", model(), "--dataset", pick(_DATASETS)]
        argv += _maybe(draw, "--json", out("file"))
    elif command == "live":
        argv += [model(), "--stream", f"fuzz-nobody-{os.getpid()}", "--timeout",
                 pick(["0.05", "0.3", "0", "-1", "nan", "inf", "abc"])]
        argv += _maybe(draw, "--sim")
        argv += _maybe(draw, "--duration", pick(["0.1", "0", "nan", "-2"]))
        argv += _maybe(draw, "--frame", pick(_FRAMES)) + _maybe(draw, "--channels", "a", "b",
                                                                 pick(["c", "a"]))
        argv += _maybe(draw, "--json", out("file")) + _maybe(draw, "--record", out("file"))
        argv += _maybe(draw, "--trace", out("file"))
        argv += _maybe(draw, "--cpu", pick(["0", "-1", "9999", "x"]))
    elif command == "human":
        argv += ([pick(_TRIALS[:5])] if valid
                 else draw(st.lists(st.sampled_from(_TRIALS[:5]), max_size=2)))
        argv += ["--stream", f"fuzz-human-{os.getpid()}"]
        argv += _maybe(draw, "--rate", pick(["0", "30", "360", "5000", "nan", "x"]))
        argv += _maybe(draw, "--wait", pick(["0", "0.05", "-1", "nan"]))
        argv += _maybe(draw, "--seed", _number(draw))
        if draw(st.booleans()):
            argv += [pick(["--loop", "--synthetic"])] + (["place"] if argv[-1] != "--loop"
                                                          else [])
            heavy = True
    else:
        heavy = True
        if command == "train":
            argv += [pick(_DATASETS), "-o", out("file")]
            argv += _maybe(draw, "--components", _number(draw))
            argv += _maybe(draw, "--holdout", pick(WORDS)) + _maybe(draw, "--coupling",
                                                                    pick(["paper", "x"]))
            argv += _maybe(draw, "--workers", _number(draw))
        elif command == "evaluate":
            argv += [model(), pick(_DATASETS)] + _maybe(draw, "--subjects", pick(WORDS))
            argv += _maybe(draw, "--json", out("file")) + _maybe(draw, "--peers")
        elif command == "cv":
            argv += [pick(_DATASETS)] + _maybe(draw, "--folds", pick(["2", "subject", "0",
                                                                      "x", "1"]))
            argv += _maybe(draw, "--workers", _number(draw)) + _maybe(draw, "--json",
                                                                      out("file"))
            argv += _maybe(draw, "-o", out("dir"))
        elif command == "demo":
            argv += _maybe(draw, "--dataset", pick(_DATASETS)) + ["-o", out("dir")]
            argv += _maybe(draw, "--shape", pick(["GShape", "Nope", ""]))
            argv += _maybe(draw, "--skip-handover")
        elif command == "plot":
            argv += _maybe(draw, model()) + ["--dataset", pick(_DATASETS), "-o", out("dir")]
        elif command == "bench lasa":
            argv += _maybe(draw, "--shapes", pick(["GShape", "Nope"])) + _maybe(
                draw, "--json", out("file"))
        elif command == "bench gmr":
            argv += _maybe(draw, "--queries", _number(draw)) + _maybe(draw, "--json",
                                                                      out("file"))
        elif command == "bench ik":
            argv += _maybe(draw, "--seed", _number(draw)) + _maybe(draw, "--json", out("file"))
        elif command == "bench peers":
            argv += ["--model", model()] + _maybe(draw, "--basis", _number(draw))
            argv += _maybe(draw, "--peers", pick(["promp", "teaser", "nobody"]))
            argv += _maybe(draw, "--json", out("file"))
        else:
            argv += ["--model", model()]
            argv += _maybe(draw, "--seconds" if "live" in command else "--minutes",
                           _number(draw))
            argv += _maybe(draw, "--rate", _number(draw)) + _maybe(draw, "--json", out("file"))
    # Anything at all, now and then (not into live or human, where an abbreviation such as
    # "--lo" or "--hu" would ask for a session that publishes forever).
    if not valid and command not in ("live", "human") and draw(st.integers(0, 4)) == 0:
        argv.insert(draw(st.integers(0, len(argv))), draw(st.text(max_size=8)))
    defect = pick(DEFECTS) if heavy else None
    return argv, defect, outputs


def _with_defect(argv, defect, outputs, command_words):
    """``argv`` with one defect the command refuses before any work."""
    argv = list(argv)
    inputs = [i for i, token in enumerate(argv) if token.startswith("in/")]
    if defect == "--bogus":
        argv.append("--bogus-option")
    elif defect == "option":
        argv.insert(len(command_words), "--no-such-thing")
    elif defect == "type":
        argv += {"train": ["--seed", "x"], "evaluate": ["--peers", "nobody"],
                 "cv": ["--folds", "x"], "demo": ["--seed", "1.5"],
                 "plot": ["--bogus"], "bench lasa": ["--seed", "x"],
                 "bench gmr": ["--queries", "0"], "bench ik": ["--seed", "x"],
                 "bench peers": ["--basis", "0"],
                 "bench live": ["--seconds", "nan"], "bench soak": ["--minutes", "-1"],
                 "replay": ["--workers", "x"], "human": ["--wait", "nan"],
                 }.get(" ".join(command_words), ["--bogus"])
    elif defect in ("missing", "not-a-dataset") and inputs:
        argv[inputs[0]] = "in/nope" if defect == "missing" else "in/random.bin"
    elif defect == "folder-for-file":
        argv += {"train": ["-o", "in"], "cv": ["--json", "in"], "demo": ["-o", "in/text.txt"],
                 "plot": ["-o", "in/text.txt"]}.get(" ".join(command_words),
                                                    ["--json", "in"])
    else:
        argv.append("--bogus-option")
    return argv


def _prepare(root: Path, outputs) -> None:
    import shutil

    for path, how, kind in outputs:
        target = root / path
        if how == "fresh" and (target.exists() or target.is_symlink()):
            # Left by an earlier example: a fresh output path is a new one.
            shutil.rmtree(target) if target.is_dir() else target.unlink()
        if how == "collide" and not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            if kind == "file":
                target.mkdir()
            else:
                target.write_text("already here")


def _run(root: Path, argv) -> tuple[int, str]:
    err = io.StringIO()
    cwd = os.getcwd()
    handler = signal.getsignal(signal.SIGTERM)
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(RUN_BUDGET_S)
    try:
        os.chdir(root)
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                code = main(argv)
            except SystemExit as exit_:
                code = exit_.code
    except _TooLong:
        pytest.fail(f"resonance {' '.join(argv)} ran longer than {RUN_BUDGET_S} s")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
        # `human` stops on SIGTERM by its own handler: not this process's.
        signal.signal(signal.SIGTERM, handler)
        os.chdir(cwd)
    return code, err.getvalue()


_COMMANDS = {"dataset", "bench"}


@pytest.mark.parametrize("command", COMMANDS)
@settings(max_examples=max(1, round(10 * _SCALE)))
@given(data=st.data())
def test_every_subcommand_exits_0_or_2_without_a_traceback_or_a_stray_file(workspace, command,
                                                                          data):
    _check(workspace, data.draw(command_lines(command), label="line"), command.split())


@pytest.mark.parametrize("line", [
    (["live", "in/model.npz", "--stream", "fuzz-none", "--timeout", "nan"], None, []),
    (["bench", "soak", "--model", "in/model.npz"], "type", []),
    (["dataset", "stats", "in/bad-data"], None, []),
    (["replay", "in/model.npz", "in/short.csv", "--sim", "--frame", "in/list.json"], None,
     []),
    (["export-cds", "in/pickle.npz", "-o", "out/x"], None, []),
    (["replay", "in/model.npz", "in/short.csv", "--label", "handover", "--json", "out/r.json",
      "--trace", "out/r.rrd"], None, []),
    (["human", "in/short.csv", "--stream", f"fuzz-human-{os.getpid()}"], None, []),
    (["dataset", "import", "motive", "in/take.csv", "-o", "out/m", "--leader", "LeaderWrist",
      "--follower", "FollowerWrist", "--label", "handover"], None, []),
    # A negative seed reached numpy's generator (found by make robustness), as did K = 0 and
    # a negative worker count.
    (["dataset", "synth", "out/a", "--dyads", "1", "--trials-per-label", "1", "--seed", "-1"],
     None, [("out/a", "fresh", "dir")]),
    (["train", "in/data", "-o", "out/m.npz", "--components", "0"], None, []),
    (["replay", "in/model.npz", "in/data", "--workers", "-1"], None, []),
    # A carriage return among the arguments split argparse's one error line in two (found by
    # make robustness).
    (["bench", "lasa", "\r", "--bogus-option"], None, []),
])
def test_shrunk_and_chosen_command_lines(workspace, line):
    _check(workspace, line)


def _check(workspace, line, words=None):
    """Run one command line (``words``: its sub-command's, e.g. ``["bench", "ik"]``); exit
    code 0 or 2, one error line, no traceback, no stray file."""
    argv, defect, outputs = line
    if words is None:
        words = argv[:3] if argv[:2] == ["dataset", "import"] else (
            argv[:2] if argv[0] in _COMMANDS else argv[:1])
    if defect is not None:
        argv = _with_defect(argv, defect, outputs, words)
    _prepare(workspace, outputs)
    before = _snapshot(workspace)
    code, err = _run(workspace, argv)
    if os.environ.get("FUZZ_LOG"):
        with open(os.environ["FUZZ_LOG"], "a") as log:
            last = (err.strip().splitlines() or [""])[-1]
            log.write(f"{code} {' '.join(argv)} | {last}\n")
    assert code in (0, 2), (argv, code, err)
    assert "Traceback" not in err, (argv, err)
    if code == 2:
        # One line: the error last (warnings may come before it), no usage block.
        lines = err.strip().splitlines()
        assert lines and ": error: " in lines[-1], (argv, err)
        assert sum(": error: " in text for text in lines) == 1, (argv, err)
        assert not any(text.startswith("usage:") for text in lines), (argv, err)
    after = _snapshot(workspace)
    stray = sorted(name for name in set(before) | set(after)
                   if before.get(name) != after.get(name) and name != "out"
                   and not name.startswith("out/"))
    assert not stray, (argv, stray)


@pytest.mark.parametrize("argv, message", [
    (["live", "in/model.npz", "--stream", "x", "--duration", "nan"],
     "argument --duration: must be a finite number, got nan"),
    (["live", "in/model.npz", "--stream", "x", "--timeout", "-1"],
     r"argument --timeout: must be in \(0, 86400\] s, got -1"),
    (["bench", "live", "--model", "in/model.npz", "--rate", "0"],
     r"argument --rate: must be in \[1, 2000\] Hz, got 0"),
    (["bench", "soak", "--model", "in/model.npz", "--minutes", "inf"],
     "argument --minutes: must be a finite number, got inf"),
    (["human", "--synthetic", "place", "--wait", "nan"],
     "argument --wait: must be a finite number, got nan"),
    (["human", "--synthetic", "handover", "--rate", "0"],
     r"argument --rate: must be in \[1, 2000\] Hz, got 0"),
])
def test_a_duration_or_rate_that_is_not_finite_and_in_range_is_refused(workspace, argv,
                                                                        message):
    """Found by reading while writing the fuzz: ``--duration nan`` ran a live session forever
    (``t >= nan`` is never true), ``--rate 0`` reached the publisher."""
    import re

    code, err = _run(workspace, argv)
    assert code == 2 and re.search(message, err.strip().splitlines()[-1]), err


@pytest.mark.parametrize("argv, message", [
    (["train"], r"^resonance train: error: the following arguments are required: DATASET, "
                r"-o/--out \(see resonance train --help\)$"),
    (["dataset", "import", "motive", "in/x.csv", "-o", "out/x", "--leader", "L",
      "--label", "handoff"],
     r"^resonance dataset import motive: error: argument --label: invalid choice: 'handoff'"),
    (["replay", "in/model.npz", "in/ds", "in/ds", "--workers", "1"],
     r"^resonance replay: error: in/ds: give one dataset folder alone, or trial files$"),
])
def test_a_usage_error_is_one_line_that_says_where_the_usage_is(workspace, argv, message):
    """argparse wrote its usage block before the error, 5-7 lines for the larger commands;
    replay given two datasets said ``--workers`` applies to a dataset folder."""
    import re

    (workspace / "in" / "ds").mkdir(exist_ok=True)
    code, err = _run(workspace, argv)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert re.search(message, err.strip()), err


@pytest.mark.parametrize("signal_name", ["SIGINT", "SIGTERM"])
def test_an_interrupt_while_the_commands_load_is_one_line(signal_name):
    """The commands' modules load (a second or two) before ``main`` handled an interrupt:
    a Ctrl-C then printed a traceback, a SIGTERM killed the process without a word."""
    # Ctrl-C as a terminal's process has it: a test run started in the background (a CI
    # job) hands its children SIGINT ignored, which Python then leaves ignored.
    loading = ("import os, signal, sys, time; import sim.cli as cli; "
               "signal.signal(signal.SIGINT, signal.default_int_handler); "
               f"cli.build_parser = lambda: os.kill(os.getpid(), signal.{signal_name}) "
               "or time.sleep(30); sys.exit(cli.main(['train']))")
    done = subprocess.run([sys.executable, "-c", loading], cwd=ROOT, capture_output=True,
                          text=True, timeout=60, check=False)
    assert (done.returncode, done.stderr) == (130, "resonance: interrupted\n")


def _checkout_status():
    status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"],
                            cwd=ROOT, capture_output=True, text=True, check=False)
    return status.stdout if status.returncode == 0 else None


@pytest.fixture(scope="module", autouse=True)
def checkout_before():
    """The checkout's status before the fuzz runs."""
    return _checkout_status()


def test_the_fuzz_left_the_checkout_as_it_was(checkout_before):
    """Nothing written into the repository either (a default output path, a cache)."""
    if checkout_before is None:
        pytest.skip("not a git checkout")
    assert _checkout_status() == checkout_before
