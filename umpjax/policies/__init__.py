"""Policies: the `Policy(init, act)` protocol, the baselines and drivers (`policies`),
the GNN (`gnn`), the registry of policy names (`policy_names`) and the one unroll over time
(`rollout`).

Layers: docs/design.md §2."""

# The baselines register their names on import: whoever reads `policy_names` sees them.
from umpjax.policies import policies  # noqa: F401
