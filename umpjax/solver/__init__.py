"""The solver layer: the batched ε-scaling auction LSAP solver (`assignment`).

Layers: docs/design.md §2."""
