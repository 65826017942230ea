"""Importers: real recordings into the trial layout (``sim.data.recordings``).

- :mod:`sim.data.importers.motive`: OptiTrack Motive CSV exports.
- :mod:`sim.data.importers.kth`: the KTH-RPL human-human handovers dataset (Khanna et al.).
- :mod:`sim.data.importers.frames`: the horizontal alignment both use (+y from leader to follower).
"""
