"""Importers: real recordings into the trial layout (``sim.recordings``).

- :mod:`sim.importers.motive`: OptiTrack Motive CSV exports.
- :mod:`sim.importers.kth`: the KTH-RPL human-human handovers dataset (Khanna et al.).
- :mod:`sim.importers.frames`: the horizontal alignment both use (+y from leader to follower).
"""
