"""Learning: the typed training parameters (`hparams`), the replay buffer (`buffer`), the
stages' learners (`imitation`, `td3`, `apg`), the stage registry (`stages`) and the
environment API (`env`).

Layers: docs/design.md §2."""
