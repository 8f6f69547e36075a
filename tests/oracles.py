"""Reference answers written with numpy + scipy, shared by the tests (scipy is a test
dependency only)."""

import numpy as np
from scipy.optimize import linear_sum_assignment


def lsap_expert_action(positions, goals, max_speed: float, dt: float) -> np.ndarray:
    """The LSAP expert's action (docs/design.md#policies) in one state, by scipy.

    positions, goals: (N, 2) -> (N, 2): each robot straight to the goal that the optimal
    assignment on D_ij = ||x_i - g_j|| gives it, at speed min(u_max, d/dt).
    """
    positions, goals = np.asarray(positions), np.asarray(goals)
    _, col = linear_sum_assignment(np.linalg.norm(positions[:, None] - goals[None], axis=-1))
    offset = goals[col] - positions
    d = np.linalg.norm(offset, axis=-1, keepdims=True)
    return offset / np.maximum(d, 1e-12) * np.minimum(max_speed, d / dt)
