"""Up-front estimates of peak memory, so that a plan too large for the machine is refused in
one line before anything compiles (instead of XLA failing to allocate hundreds of GB).

The estimates count the large arrays only and are meant to be the right order of
magnitude, not XLA's exact peak: per simulation or state rolled out or sensed at once,
N × N float32 arrays (robot–robot and robot–goal distances, the k-nearest rounds, the
expert's auction: about `PAIR_BYTES` per pair); per stored world state, its (N, 2)
fields; for an evaluation, per simulation what the host keeps and the bootstrap draws
(`evaluation_bytes`), and the animation's frames.
"""

from __future__ import annotations

import os

from umpjax.reporting.stats import RESAMPLES

PAIR_BYTES = 32  # ≈ 8 float32 N × N arrays alive at once per simulation (a training batch)
# per robot pair of a compiled rollout with N × N arrays (all-pairs sensing, the LSAP
# expert's and CAPT's auction), on top of `ROBOT_BYTES` per robot: fitted on XLA's
# numbers of LSAP's compiled evaluation call, 11.0 MB at N = 800 and 31.4 MB at 1600
# (7.4 bytes a pair, 7.8 KB a robot; XLA fuses most N × N temporaries away).
ROLLOUT_PAIR_BYTES = 8
STATE_BYTES = 48  # per robot of a stored state: positions, goals, velocity, actions, reward
STEP_BYTES = 16  # per simulation and time step kept: coverage, collisions, ...
# per robot of a rollout without N × N arrays (the cell list and a policy without an
# N × N matrix): the GNN's activations, the cell list's sort and slots, the sampler's 128
# candidates and hashed table. Fitted on XLA's own numbers: the compiled evaluation call
# of the shipped GNN (one simulation, T = 200; `memory_analysis()`: arguments + outputs +
# temporaries) holds 6.7 KB per robot at N = 1000, 4000 and 10⁵ (672 MB); with 20 % headroom.
# The process adds about 0.5 GB of its own (JAX, the compiled code), counted already in
# what `available_bytes` reads when the gate runs.
ROBOT_BYTES = 8 * 1024
# per simulation of an evaluation, on the host: the bootstrap's resample indices and
# counts (int64 and float64 per resample), the key, c(t) in a few copies (float32 off the
# device, float64, pooled), and its per-simulation metrics in results.json (a Python float
# and its text, four metrics, in every row of the cell)
BOOTSTRAP_BYTES = 16 * RESAMPLES
SIM_STEP_BYTES = 3 * 8
SIM_ROW_BYTES = 4 * 64
# the animation (`gifs.animate_rollout`'s defaults): 400 × 400 RGBA frames, every 4th
# state, held until the GIF is written, and its N × N distances per frame (float64)
FRAME_BYTES = 400 * 400 * 4
FRAME_STRIDE = 4


def rollout_bytes(n_agents: int, simulations: int, horizon: int, all_pairs: bool = True) -> int:
    """`simulations` rollouts of N robots over `horizon` steps vmapped in one call.

    `ROBOT_BYTES` per robot, and `ROLLOUT_PAIR_BYTES` per pair unless all_pairs is False
    and the world's neighbour search is the cell list (N >= `neighbors.CELL_LIST_MIN_N`):
    a policy without an N × N matrix (not LSAP or CAPT). Within a factor of 2 of XLA's
    own numbers (tests/test_memory.py)."""
    from umpjax.sim import neighbors

    pairs = all_pairs or not neighbors.uses_grid(n_agents)
    per_sim = ROBOT_BYTES * n_agents + (ROLLOUT_PAIR_BYTES * n_agents**2 if pairs else 0)
    return simulations * (per_sim + STEP_BYTES * (horizon + 1))


def trajectory_bytes(n_agents: int, simulations: int, horizon: int) -> int:
    """The positions of `simulations` rollouts kept at every step, float32 (N, 2) each
    (an evaluation records them for the animation)."""
    return simulations * (horizon + 1) * n_agents * 2 * 4


def evaluation_bytes(n_agents: int, simulations: int, horizon: int, rows: int, gif: bool) -> int:
    """What an evaluation holds on the host besides its compiled calls: per simulation of a
    cell (`simulations`: num_sims times the seeds of a learned policy) its results and
    bootstrap, the per-simulation metrics of `rows` rows, the bootstrap of a c(t) curve
    (its resample means), and with `gif` the animation's frames."""
    per_sim = BOOTSTRAP_BYTES + 8 + SIM_STEP_BYTES * (horizon + 1) + SIM_ROW_BYTES * rows
    curve = 2 * 8 * RESAMPLES * (horizon + 1)
    frames = (horizon // FRAME_STRIDE + 2) * FRAME_BYTES + 2 * 8 * n_agents**2 if gif else 0
    return simulations * per_sim + curve + frames


def stage_bytes(world, block, eval_sims: int) -> int:
    """One training stage: its replay buffer, an epoch's collected states, and the largest
    of its rollouts (collection, evaluation) and update batches. `block` is a stage's
    params; fields it lacks (a stage without a buffer) count as 0; a stage whose rollouts
    have team sizes of their own (`sizes(world)`) counts its largest."""
    n, horizon = (
        max(block.sizes(world)) if hasattr(block, "sizes") else world.n_agents,
        world.horizon,
    )
    trajectories = getattr(block, "trajectories", 0)
    at_once = getattr(block, "rollout_group", 0) or trajectories
    stored = (getattr(block, "buffer_size", 0) + trajectories * horizon) * n * STATE_BYTES
    batch = 2 * getattr(block, "batch_size", 0) * PAIR_BYTES * n**2  # a state and the next
    return stored + max(
        rollout_bytes(n, at_once, horizon), rollout_bytes(n, eval_sims, horizon), batch
    )


def available_bytes() -> tuple[int, str]:
    """(bytes, where): the default device's memory limit, or the host's available RAM."""
    import jax

    device = jax.devices()[0]
    stats = device.memory_stats() if device.platform != "cpu" else None
    if stats and "bytes_limit" in stats:
        return int(stats["bytes_limit"]), f"{device.platform} device memory"
    try:
        with open("/proc/meminfo") as f:
            fields = dict(line.split(":", 1) for line in f)
        return int(fields["MemAvailable"].split()[0]) * 1024, "available RAM"
    except (OSError, KeyError, ValueError):
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"), "RAM"


def check(needed: int, subject: str, remedy: str) -> None:
    """ValueError in one line when `needed` bytes exceed what this machine has.

    subject: the field and value that decide the size ('n_agents=100000'); remedy: what
    to lower.
    """
    available, where = available_bytes()
    if needed > available:
        raise ValueError(
            f"{subject}: needs about {needed / 1e9:.3g} GB at its peak "
            f"(estimate), more than the {available / 1e9:.3g} GB of {where}; "
            f"lower {remedy}"
        )
