"""Embodiment and sessions: recordings I/O, synthetic humans, PyBullet iCub, LSL streams,
Rerun tracing, benchmarks and the ``resonance`` command.

This is the only layer that touches files, clocks, processes, sockets and plotting; it imports
``intent`` and ``dynamics``, never the other way round.
"""
