"""The paper's numbers (its Tables I and II), and those of one cell for a results.json row
(`paper_values`), so that every table can set a run beside the paper (docs/design.md §3,
§14)."""

from __future__ import annotations

from umpjax.sim.world import WorldParams

# Paper Table I (N=100, ρ=1, 50 simulations): discounted coverage, collisions, near.
PAPER_TABLE1 = {
    "LSAP": (0.84, 4.10, 42.80),
    "CAPT": (0.70, 0.00, 2.18),
    "GNN (IL)": (0.72, 45.20, 75.90),
    "GNN (TD3)": (0.76, 0.02, 1.28),
    "0-Hop": (0.57, 10241.38, 10614.20),
    "1-Hop": (0.70, 40.90, 147.58),
}
# Paper Table II: GNN (TD3) collisions per 100 robots, {ρ: values for N = 20..500}.
PAPER_TABLE2_NS = (20, 50, 100, 200, 500)
PAPER_TABLE2 = {
    0.2: (152.20, 119.56, 99.94, 72.45, 57.76),
    0.5: (16.40, 10.08, 9.24, 8.30, 8.28),
    1.0: (0.20, 0.28, 0.00, 0.20, 0.89),
    2.0: (0.40, 0.00, 0.50, 0.01, 0.04),
    5.0: (0.00, 0.04, 0.04, 0.04, 0.10),
}


def paper_values(label: str | None, params: WorldParams) -> dict:
    """The paper's numbers for the cell `params` of the policy it calls `label`.

    label: 'LSAP', 'GNN (TD3)', ... (`policy_names.paper_label`), or None. The numbers are
    the `paper_*` fields of a results.json row, given only where the paper has the cell
    and the world is the default one (docs/design.md §3, §14).
    """
    if label is None or params.replace(n_agents=100, density=1.0) != WorldParams():
        return {}
    out = {}
    if params.n_agents == 100 and params.density == 1.0 and label in PAPER_TABLE1:
        out.update(
            zip(
                ("paper_discounted_coverage", "paper_collisions", "paper_near_collisions"),
                PAPER_TABLE1[label],
            )
        )
    if (
        label == "GNN (TD3)"
        and params.density in PAPER_TABLE2
        and params.n_agents in PAPER_TABLE2_NS
    ):
        out["paper_collisions_per_100"] = PAPER_TABLE2[params.density][
            PAPER_TABLE2_NS.index(params.n_agents)
        ]
    if out:
        out["paper_reference"] = label
    return out
