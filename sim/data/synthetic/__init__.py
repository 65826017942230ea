"""A generative model of the paper's seated-dyad scenario: a leader hands an object over or places
it on a tower between the partners, a follower reacts. Documented in ``datasets/hhi/README.md``.

Modules: :mod:`~sim.data.synthetic.scene` (per-dyad geometry), :mod:`~sim.data.synthetic.motion`
(bell-shaped reaches), :mod:`~sim.data.synthetic.artefacts` (motion-capture artefacts),
:mod:`~sim.data.synthetic.generate` (trials and the dataset).
"""

from sim.data.synthetic.generate import synthesize_dataset, write_synthetic_dataset

__all__ = ["synthesize_dataset", "write_synthetic_dataset"]
