"""The world outside the math, one subpackage per kind of outside world.

- :mod:`sim.data`: the trial layout, importers of real recordings, the synthetic generator,
  statistics;
- :mod:`sim.replay`: recorded trials streamed through the pipeline offline;
- :mod:`sim.plots`: matplotlib figures;
- :mod:`sim.bench`: benchmarks beside their peers;
- :mod:`sim.commands`: the ``resonance`` command (parse, call, print), entered through
  :mod:`sim.cli`.

This is the only layer that touches files, clocks, processes, sockets and plotting; it imports
``intent`` and ``dynamics``, never the other way round.
"""
