"""Learning: the typed training parameters (`hparams`), the replay buffer (`buffer`), the
stages' learners (`imitation`, `td3`, `apg`), the stage registry (`stages`) and the
environment API (`env`).

Layers: docs/design.md §2."""

# The built-in stages register on import, in pipeline order: the order of
# `stages.REGISTRY`, whose index is folded into each stage's PRNG key.
# isort: off
from umpjax.learning import imitation  # noqa: F401
from umpjax.learning import td3  # noqa: F401
from umpjax.learning import apg  # noqa: F401

# isort: on
