"""Recorded and generated motions: the trial layout and its files (:mod:`sim.data.recordings`),
importers of real recordings (:mod:`sim.data.importers`), the synthetic human-human generator
(:mod:`sim.data.synthetic`) and descriptive statistics (:mod:`sim.data.stats`)."""
