"""Rerun tracing of replays and live sessions: entity paths (:mod:`sim.trace.paths`), the
viewer's layout (:mod:`sim.trace.blueprint`) and the observer that writes ``.rrd`` files
(:mod:`sim.trace.tracer`). Only this subpackage imports ``rerun``."""
