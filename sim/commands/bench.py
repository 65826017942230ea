"""``resonance bench``: performance and accuracy benchmarks, side by side with peers."""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

from dynamics.errors import MotorResonanceError
from sim.bench.machine import describe_machine, machine_line
from sim.bench.peers import PROMP_BENCH_WEIGHTS
from sim.commands.arguments import count, minutes, rate_hz, seconds, seed
from sim.commands.evaluate import add_peers_argument
from sim.commands.outputs import FILE, write_json_report


def register(subparsers) -> None:
    parser = subparsers.add_parser("bench", help="benchmarks side by side with peers")
    targets = parser.add_subparsers(dest="target", metavar="TARGET", required=True)

    lasa = targets.add_parser("lasa", help="SEDS on the LASA handwriting set (ds-opt protocol)")
    lasa.add_argument("--shapes", nargs="+", metavar="NAME",
                      help="shapes to run (default: the 26 single-pattern shapes)")
    lasa.add_argument("--seed", type=seed, default=0, help="seed of the fits (default 0)")
    lasa.add_argument("--json", type=Path, metavar="FILE", help="also write the results here")
    lasa.set_defaults(run=run_lasa, outputs={"json": FILE})

    gmr = targets.add_parser("gmr", help="GMR speed against the gmr package")
    gmr.add_argument("--queries", type=count, default=100_000,
                     help="batched queries (100000)")
    gmr.add_argument("--single-queries", type=count, default=2_000,
                     help="single queries timed one by one (2000)")
    gmr.add_argument("--json", type=Path, metavar="FILE", help="also write the results here")
    gmr.set_defaults(run=run_gmr, outputs={"json": FILE})

    ik = targets.add_parser("ik", help="the arm's IK solvers on the same grid of targets")
    ik.add_argument("--seed", type=seed, default=0, help="seed of the workspace map (default 0)")
    ik.add_argument("--json", type=Path, metavar="FILE", help="also write the results here")
    ik.set_defaults(run=run_ik, outputs={"json": FILE})

    live = targets.add_parser("live", help="a live session on loopback LSL, against budgets")
    live.add_argument("--model", type=Path, required=True, metavar="MODEL",
                      help="a trained model file")
    live.add_argument("--seconds", type=seconds, default=60.0, help="session length (60)")
    live.add_argument("--rate", type=rate_hz, default=120.0, help="stream rate, Hz (120)")
    live.add_argument("--json", type=Path, metavar="FILE", help="also write the results here")
    live.set_defaults(run=run_live, outputs={"json": FILE})

    soak = targets.add_parser("soak", help="a long live session at 240 Hz: memory, misses")
    soak.add_argument("--model", type=Path, required=True, metavar="MODEL",
                      help="a trained model file")
    soak.add_argument("--minutes", type=minutes, default=10.0, help="session length (10)")
    soak.add_argument("--rate", type=rate_hz, default=240.0, help="stream rate, Hz (240)")
    soak.add_argument("--json", type=Path, metavar="FILE", help="also write the results here")
    soak.set_defaults(run=run_soak, outputs={"json": FILE})

    pipeline = targets.add_parser("pipeline", help="latency of one follower-pipeline step")
    pipeline.add_argument("--model", type=Path, required=True, metavar="MODEL",
                          help="a trained model file")
    pipeline.add_argument("--dataset", type=Path, default=None, metavar="DIR",
                          help="trials to stream (default: the shipped datasets/hhi)")
    pipeline.add_argument("--json", type=Path, metavar="FILE", help="also write the results here")
    pipeline.set_defaults(run=run_pipeline, outputs={"json": FILE})

    peers = targets.add_parser("peers", help="the cost of one recognition decision, ours "
                               "beside the peers")
    peers.add_argument("--model", type=Path, required=True, metavar="MODEL",
                       help="a trained model file (the peers are fitted on its training "
                            "trials, timed on its held-out ones)")
    add_peers_argument(peers, "fitted on the model's training trials")
    peers.add_argument("--basis", type=count, default=PROMP_BENCH_WEIGHTS, metavar="N",
                       help=f"the ProMPs' basis functions per dimension "
                            f"({PROMP_BENCH_WEIGHTS})")
    peers.add_argument("--json", type=Path, metavar="FILE", help="also write the results here")
    peers.set_defaults(run=run_peers, outputs={"json": FILE})


def _report(path: Path | None, payload: dict, machine: dict) -> None:
    """Say where the benchmark was measured (one line on stdout, ``machine`` in the JSON) and
    write the JSON if asked."""
    print(machine_line(machine))
    payload["machine"] = machine
    if path is not None:
        write_json_report(path, payload)


def run_lasa(args) -> int:
    from sim.bench.lasa import LASA_SHAPES, PUBLISHED, evaluate_shape, summarise
    from sim.commands.progress import Progress

    machine = describe_machine()
    shapes = args.shapes or list(LASA_SHAPES)
    # Refuse every unknown name before spending minutes on the known ones.
    unknown = [s for s in shapes if s not in LASA_SHAPES]
    if unknown:
        raise MotorResonanceError(f"unknown LASA shape(s) {', '.join(unknown)}; choose from "
                                  f"{', '.join(LASA_SHAPES)}")
    progress = Progress(len(shapes), "shape")
    records = []
    for name in shapes:
        records.append(evaluate_shape(name, seed=args.seed))
        progress.step(name)
    mean = summarise(records)
    head = (f"{'shape':<17}{'K':>3}{'fit s':>7} | {'train RMSE':>10}{'edot':>7}{'DTWD':>8} | "
            f"{'test RMSE':>10}{'edot':>7}{'DTWD':>8} | {'max eig':>8}  conv")
    print(head)
    print("-" * len(head))
    for r in records:
        tr, te = r["train"], r["test"]
        print(f"{r['name']:<17}{r['K']:>3}{r['fit_s']:>7.2f} | {tr['rmse']:>10.2f}"
              f"{tr['edot']:>7.3f}{tr['dtwd']:>8.0f} | {te['rmse']:>10.2f}{te['edot']:>7.3f}"
              f"{te['dtwd']:>8.0f} | {r['max_sym_eig']:>8.3f}  {'yes' if r['converged'] else 'NO'}")
    print("-" * len(head))
    fit_times = [r["fit_s"] for r in records]
    tr, te = mean["train"], mean["test"]
    print(f"{'mean (ours)':<17}{'':>3}{statistics.median(fit_times):>7.2f} | {tr['rmse']:>10.2f}"
          f"{tr['edot']:>7.3f}{tr['dtwd']:>8.0f} | {te['rmse']:>10.2f}{te['edot']:>7.3f}"
          f"{te['dtwd']:>8.0f} | {max(r['max_sym_eig'] for r in records):>8.3f}  "
          f"{sum(r['converged'] for r in records)}/{len(records)}")
    for label, ref in PUBLISHED.items():
        train = ref.get("train")
        left = (f"{train['rmse']:>10.2f}{train['edot']:>7.3f}{train['dtwd']:>8.0f}" if train
                else f"{'-':>10}{'-':>7}{'-':>8}")
        t = ref["test"]
        print(f"{label:<27} | {left} | {t['rmse']:>10.2f}{t['edot']:>7.3f}"
              f"{t['dtwd']:>8.0f} |")
    print("(fit s in the mean row is the median over shapes; published: the means over the 26 "
          "shapes in Figueroa & Billard, CoRL 2018)")
    _report(args.json, {"shapes": records, "mean": mean,
                        "median_fit_s": statistics.median(fit_times), "published": PUBLISHED},
            machine)
    return 0


def run_gmr(args) -> int:
    from sim.bench.gmr import run_gmr_benchmark

    machine = describe_machine()
    result = run_gmr_benchmark(n_batch=args.queries, n_single=args.single_queries)
    b, s = result["batch"], result["single"]
    print(f"GMR, K = {result['model']['n_components']}, 2-D in, 2-D out")
    print(f"{'':<28}{'ours':>12}{'gmr ' + result['gmr_version']:>12}{'speedup':>10}")
    batch_label = f"{b['n_queries']} queries, batched"
    print(f"{batch_label:<28}{b['ours_s'] * 1e3:>10.1f}ms"
          f"{b['gmr_s'] * 1e3:>10.1f}ms{b['speedup']:>9.1f}x")
    print(f"{'one query':<28}{s['ours_us']:>10.1f}us{s['gmr_us']:>10.1f}us{s['speedup']:>9.1f}x")
    print(f"max |ours - gmr| = {result['max_abs_difference']:.2e} "
          f"({'agree' if result['agree'] else 'DISAGREE'} within 1e-9)")
    _report(args.json, result, machine)
    return 0 if result["agree"] else 1


def run_ik(args) -> int:
    from sim.bench.ik import run_ik_benchmark
    from sim.robot.config import RobotConfig

    machine = describe_machine()
    result = run_ik_benchmark(RobotConfig(), seed=args.seed, progress=lambda name: print(
        f"  done: {name}", file=sys.stderr, flush=True))
    print(f"right-arm position IK, torso still, {result['targets']} reachable grid targets")
    print(f"{'solver':<8}{'use':<10}{'median mm':>10}{'p95 mm':>8}{'max mm':>8}{'<= 1 mm':>9}"
          f"{'limit viol.':>12}{'ms/solve':>10}")
    for name, r in result["solvers"].items():
        if "unavailable" in r:
            print(f"{name:<8}unavailable: {r['unavailable']}")
            continue
        for use in ("cold", "tracking"):
            u = r[use]
            print(f"{name:<8}{use:<10}{u['median_mm']:>10.2f}{u['p95_mm']:>8.2f}"
                  f"{u['max_mm']:>8.1f}{u['within_1mm']:>9.3f}{u['limit_violations']:>12}"
                  f"{u['ms_per_solve']:>10.2f}")
    print("(cold: each target from the rest pose; tracking: a 1 s path at 100 Hz to each "
          "target, each tick from the previous solution)")
    _report(args.json, result, machine)
    return 0


def run_live(args) -> int:
    from intent.bundle import load_handover_model
    from sim.bench.live import run_live_benchmark
    from sim.commands.live import print_report, raise_if_failed

    machine = describe_machine()
    report = run_live_benchmark(load_handover_model(args.model), args.seconds, args.rate)
    print(f"live session on loopback LSL, {_length(report, args.seconds)} at {args.rate:g} "
          f"Hz, through the simulated iCub:")
    print_report(report)
    _print_stalls(report)
    _report(args.json, report, machine)
    raise_if_failed(report)
    return 0


def _length(report: dict, planned_s: float) -> str:
    """The session's length for a benchmark's header: ``planned_s`` (s), or how long it ran
    when it was interrupted (Ctrl-C, SIGTERM)."""
    if report["ended"] != "interrupted":
        return f"{planned_s:g} s"
    ran = ("before its first sample" if report["first_sample_s"] is None
           else f"after {report['duration_s']:.1f} s")
    return f"{planned_s:g} s, interrupted {ran},"


def _print_stalls(report: dict) -> None:
    stalls = report["machine_stalls"]
    cpu = report["session_cpu"]
    own = [stall for stall in stalls["stalls"] if stall["cpu"] == cpu]
    worst = max((stall["late_ms"] for stall in own), default=None)
    on_stall = sum(tick["missed"] + tick["skipped_after"] for tick in report["missed_ticks"]
                   if tick["machine_stalled"])
    print(f"the machine, a bare real-time loop on each core ({', '.join(map(str, stalls['cores']))}"
          f") beside the session: {stalls['count']} starts more than "
          f"{stalls['threshold_ms']:g} ms late, {len(own)} on the session's core {cpu}"
          + ("" if worst is None else f" (the worst {worst:.1f} ms)")
          + f"; {on_stall} of the {report['deadline_misses']} deadline misses came with one of "
          f"those")


def run_soak(args) -> int:
    from intent.bundle import load_handover_model
    from sim.bench.live import run_live_benchmark
    from sim.commands.live import print_report, raise_if_failed

    machine = describe_machine()
    report = run_live_benchmark(load_handover_model(args.model), 60.0 * args.minutes,
                                args.rate, memory=True)
    memory = report["memory_mb"]
    print(f"soak: {_length(report, 60.0 * args.minutes)} at {args.rate:g} Hz through the "
          f"simulated iCub")
    print_report(report)
    _print_stalls(report)
    print(_memory_line(memory))
    _report(args.json, report, machine)
    raise_if_failed(report)
    return 0


def _memory_line(memory: dict) -> str:
    """The soak's resident memory, from its ``memory_mb`` record."""
    from sim.bench.live import MEMORY_PERIOD_S, WARM_AFTER_S

    growth = memory["growth_after_first_minute"]
    peak = "no sample" if memory["max"] is None else f"max {memory['max']:.1f} MB"
    if growth is None:
        return (f"resident memory: {peak}; no growth after the first minute: the soak was too "
                f"short (two samples {MEMORY_PERIOD_S:g} s apart from {WARM_AFTER_S:g} s on "
                f"are needed; give --minutes 2 or more)")
    return f"resident memory: {peak}, growth after the first minute {growth:+.1f} MB"


def run_pipeline(args) -> int:
    import numpy as np

    from intent.bundle import load_handover_model
    from sim.bench.pipeline import step_times_us
    from sim.commands.demo import SHIPPED_DATASET
    from sim.data.recordings import read_dataset

    machine = describe_machine()
    model = load_handover_model(args.model)
    dataset = read_dataset(args.dataset or SHIPPED_DATASET)
    us = np.concatenate([step_times_us(model, trial) for trial in dataset.trials])
    result = {"steps": int(us.size), "trials": len(dataset), "median_us": float(np.median(us)),
              "p99_us": float(np.percentile(us, 99)), "max_us": float(us.max()),
              "budget_us": 1000.0}
    print(f"pipeline step over {result['trials']} trials ({result['steps']} samples): median "
          f"{result['median_us']:.0f} us, p99 {result['p99_us']:.0f} us, max "
          f"{result['max_us']:.0f} us (budget: well under 1000 us; a 120 Hz stream gives "
          f"8333 us per sample)")
    _report(args.json, result, machine)
    return 0


def run_peers(args) -> int:
    from dynamics.errors import DataError
    from intent.bundle import load_handover_model
    from sim.bench.peers import run_peers_benchmark
    from sim.commands.evaluate import model_trials, wanted_peers

    machine = describe_machine()
    model = load_handover_model(args.model)
    train, timed, why = model_trials(model)
    if train is None:
        raise DataError(f"cannot fit the peers: {why}", args.model)
    names = wanted_peers(args.peers, "bench")
    print(f"fitting the peers ({', '.join(names) or 'none'}) on the model's {len(train)} "
          f"training trials, timing every method on {len(timed)} "
          f"{'held-out' if timed is not train else 'training'} trials", file=sys.stderr,
          flush=True)
    result = run_peers_benchmark(model, train, timed, names, args.basis,
                                 progress=lambda label: print(f"  timed: {label}",
                                                              file=sys.stderr, flush=True))
    print(f"{'method':<20}{'one decision':>14}{'x ours':>8}{'decisions/s':>13}{'core':>8}")
    for name in ("ours", *names):
        m = result[name]
        steps = "1" if m["ours_steps"] is None else f"{m['ours_steps']:.1f}"
        print(f"{name:<20}{m['decision_us']:>11.0f} us{steps:>8}{m['decisions_per_s']:>13.0f}"
              f"{m['core_share']:>8.1%}")
    print("(ours: one pipeline step per sample; the ProMPs: one observation of their grid, "
          "amortized over a trial's prefixes; TEASER: one prefix, its classifier and one-class "
          "SVM; medians over the timed trials)")
    _report(args.json, result, machine)
    return 0
