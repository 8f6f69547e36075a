"""Policies: the `Policy(init, act)` protocol, the baselines and drivers (`policies`),
the GNN (`gnn`), their names (`policy_names`) and the one unroll over time (`rollout`).

Layers: docs/design.md §2."""
