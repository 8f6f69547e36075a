"""Learning: one folder per training stage (`imitation`, `td3`, `apg`: each its params and
its learner), the stage registry (`stages`), the whole typed training config (`hparams`),
what IL and APG share over the epochs (`optim`), the replay buffer (`buffer`), the
environment API (`env`) and the trained policies of a workdir (`trained`).

Layers: docs/design.md §2."""

# The built-in stages register on import; their order in `stages.REGISTRY` and their PRNG
# keys are fixed by their specs' `key_index`, not by the order of these imports.
from umpjax.learning import apg, imitation, td3  # noqa: F401
