"""``resonance bench ik``: the arm's IK solvers side by side on the same grid of reachable targets.

The grid: points 3 cm apart in a box in front of the robot (root frame: 5-40 cm forward, 5 cm
left to 40 cm right of the midline, 15 cm below to 30 cm above the root), kept where the
workspace map (200 000 samples, a separate seed from the controller's map) has a reachable hand
point within 3 mm. Two uses are timed:

- *cold*: each target solved from the rest pose (how far the solver gets on its own);
- *tracking*: the control loop's use, a straight 1 s path at 100 Hz from the rest hand to each
  target, every tick solved from the previous tick's solution.

For each: the final position error (median, 95th percentile, max; fraction within 1 mm), joint
limit violations and time per solve.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from sim.robot.config import RobotConfig
from sim.robot.ik import IK_SOLVERS, make_ik
from sim.robot.workspace import map_workspace

__all__ = ["target_grid", "run_ik_benchmark"]

GRID_STEP_M = 0.03
GRID_BOX_M = ((-0.40, -0.05), (-0.05, 0.40), (-0.15, 0.30))
GRID_REACH_TOLERANCE_M = 0.003
GRID_SAMPLES = 200_000
TRACK_TICKS = 100


def target_grid(config: RobotConfig, rng: np.random.Generator) -> np.ndarray:
    """The benchmark's reachable targets ``(n, 3)`` (m, root frame); see the module docstring."""
    workspace = map_workspace(replace(config, workspace_samples=GRID_SAMPLES), rng)
    axes = [lo + GRID_STEP_M * np.arange(int(round((hi - lo) / GRID_STEP_M)) + 1)
            for lo, hi in GRID_BOX_M]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    distance, _ = workspace.tree.query(grid)
    return grid[distance <= GRID_REACH_TOLERANCE_M]


def _summary(errors, violations, seconds) -> dict:
    errors = np.asarray(errors)
    return {"median_mm": float(np.median(errors) * 1e3),
            "p95_mm": float(np.percentile(errors, 95) * 1e3), "max_mm": float(errors.max() * 1e3),
            "within_1mm": float(np.mean(errors <= 1e-3)), "limit_violations": int(violations),
            "ms_per_solve": float(np.mean(seconds) * 1e3)}


def _violates(solver, q) -> bool:
    return bool(np.any(q < solver.lower - 1e-9) or np.any(q > solver.upper + 1e-9))


def run_ik_benchmark(config: RobotConfig, solvers=IK_SOLVERS, seed: int = 0,
                     progress=None) -> dict:
    """Both uses for every solver; ``{"targets", "solvers": {name: {"cold", "tracking"}}}``.
    A solver whose optional dependency is missing is reported as ``{"unavailable": why}``."""
    from dynamics.errors import MotorResonanceError

    grid = target_grid(config, np.random.default_rng(seed))
    rest = np.asarray(config.rest_pose_rad, dtype=float)
    result = {"targets": int(grid.shape[0]), "solvers": {}}
    for name in solvers:
        try:
            solver = make_ik(name, config)
        except MotorResonanceError as error:
            result["solvers"][name] = {"unavailable": str(error)}
            continue
        try:
            start_hand = solver.forward(rest)
            cold_errors, cold_violations, cold_times = [], 0, []
            track_errors, track_violations, track_times = [], 0, []
            for target in grid:
                began = time.perf_counter()
                solved = solver.solve(target, rest)
                cold_times.append(time.perf_counter() - began)
                cold_errors.append(solved.error_m)
                cold_violations += _violates(solver, solved.q)
                q = rest
                for k in range(1, TRACK_TICKS + 1):
                    waypoint = start_hand + (k / TRACK_TICKS) * (target - start_hand)
                    began = time.perf_counter()
                    solved = solver.solve(waypoint, q)
                    track_times.append(time.perf_counter() - began)
                    q = solved.q
                    track_violations += _violates(solver, q)
                track_errors.append(solved.error_m)
            result["solvers"][name] = {
                "cold": _summary(cold_errors, cold_violations, cold_times),
                "tracking": _summary(track_errors, track_violations, track_times)}
        finally:
            solver.close()
        if progress is not None:
            progress(name)
    return result
