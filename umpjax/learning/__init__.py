"""Learning: the typed training parameters (`hparams`), the replay buffer (`buffer`), the
stages' learners (`imitation`, `td3`, `apg`), the stage registry (`stages`) and the
environment API (`env`).

Layers: docs/design.md §2."""

# The built-in stages register on import; their order in `stages.REGISTRY` and their PRNG
# keys are fixed by their specs' `key_index`, not by the order of these imports.
from umpjax.learning import apg, imitation, td3  # noqa: F401
