"""The simulator: the world and its start layouts (`world`), neighbour search
(`neighbors`) and the paper's metrics (`metrics`).

Layers: docs/design.md §2."""
