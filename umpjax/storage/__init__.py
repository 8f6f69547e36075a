"""Storage: workdirs and the atomic write (`workdirs`), orbax checkpoints and exported
policies (`checkpoints`), a workdir's trained policies (`trained`) and the shipped ones
(`pretrained`).

Layers: docs/design.md §2."""
