"""The layout the viewer opens on: the scene in 3-D beside the evidence, each sample's evidence,
the gate and decisions, the filter, ``Psi``, the command and the joints, and the event log
(the unbounded evidence ``L`` and the reach phase are in the trace, not in a view)."""

from __future__ import annotations

import rerun.blueprint as rrb

from . import paths

__all__ = ["replay_blueprint"]


def replay_blueprint() -> rrb.Blueprint:
    """The default blueprint of a replay or live trace."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(name="scene", origin=paths.WORLD),
                rrb.TextLogView(name="events", origin=paths.EVENTS),
                row_shares=[4, 1]),
            rrb.Vertical(
                rrb.TimeSeriesView(name="evidence S and thresholds (nats)",
                                   origin="plots/evidence"),
                rrb.TimeSeriesView(name="each sample's evidence (nats)",
                                   origin=paths.SAMPLE_EVIDENCE),
                rrb.TimeSeriesView(name="gate phase, decision, forced decision, engaged",
                                   contents=[paths.GATE, paths.DECISION, paths.FORCED,
                                             paths.ENGAGED]),
                rrb.TimeSeriesView(name="filter: speed (m/s), squared Mahalanobis distance",
                                   origin="plots/filter"),
                rrb.TimeSeriesView(name="Psi, the coupling's inputs", origin=paths.PSI),
                rrb.TimeSeriesView(name="follower command (m/s)", origin=paths.COMMAND),
                rrb.TimeSeriesView(name="right-arm joints (rad)", origin=paths.JOINTS)),
            column_shares=[3, 2]),
        collapse_panels=True)
