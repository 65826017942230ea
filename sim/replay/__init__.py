"""Offline replay of recorded trials through the pipeline: the held-out evaluation
(:mod:`sim.replay.evaluation`)."""
