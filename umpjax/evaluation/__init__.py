"""Evaluation: cells, paired simulations and rows (`evaluation`) and the memory gate
(`memory`).

Layers: docs/design.md §2."""
