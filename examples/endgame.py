"""Where a learned policy stops short: its coverage over time beside the LSAP expert's,
and the robots that cover no goal at t = T.

    python examples/endgame.py --workdir=pretrained/edge --sims=20 --out=runs/endgame.png

A robot is idle at T when no goal lies within its coverage radius. For each idle robot it
prints how fast it moves over the last steps, how far it gets (net displacement against
path length: a robot that dithers in place has a long path and no displacement), whether
a free goal is among the k goals it observes, and how far the nearest free goal is. The
figure shows c(t) of both policies and one world at T: covered goals, free goals, the
idle robots and their paths over the last 50 steps.
"""

from __future__ import annotations

import argparse

import jax
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from umpjax.learning import trained  # noqa: E402
from umpjax.policies import policies  # noqa: E402
from umpjax.policies.rollout import rollout_batch  # noqa: E402
from umpjax.reporting import charts  # noqa: E402
from umpjax.sim.world import WorldParams, free_goals  # noqa: E402
from umpjax.storage import checkpoints, pretrained  # noqa: E402

TAIL = 50  # steps of the idle robots' paths shown and measured


def idle_robots(positions: np.ndarray, goals: np.ndarray, world: WorldParams) -> dict:
    """The idle robots of each simulation at T and what they do. positions (B, T+1, N, 2),
    goals (B, N, 2) -> per-robot arrays over every idle robot of the batch."""
    out = {"speed": [], "net": [], "path": [], "free_seen": [], "free_distance": []}
    for x, g in zip(positions, goals):
        d = np.linalg.norm(x[-1][:, None] - g[None], axis=-1)  # (robots, goals)
        within = d < world.coverage_radius
        idle, free = ~within.any(1), ~within.any(0)
        tail = x[-TAIL - 1 :, idle]  # (TAIL + 1, idle, 2)
        steps = np.linalg.norm(np.diff(tail, axis=0), axis=-1)
        out["speed"] += list(steps[-1] / world.dt)
        out["net"] += list(np.linalg.norm(tail[-1] - tail[0], axis=-1))
        out["path"] += list(steps.sum(0))
        if world.goal_sensing == "free":  # the goals the policy observes
            observed = np.asarray(free_goals(x[-1], g, world.k, world.coverage_radius))[idle]
        else:
            observed = np.argsort(d[idle], axis=1)[:, : world.k]
        out["free_seen"] += list(free[observed].any(1))
        if free.any():
            out["free_distance"] += list(d[idle][:, free].min(1))
    return {name: np.asarray(v, float) for name, v in out.items()}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", default=pretrained.path("edge"))
    parser.add_argument("--sims", type=int, default=20)
    parser.add_argument("--n_agents", type=int, default=100)
    parser.add_argument("--density", type=float, default=1.0)
    parser.add_argument("--out", default="runs/endgame.png")
    args = parser.parse_args(argv)
    if args.sims < 1 or args.n_agents < 2:
        parser.error(f"--sims={args.sims}, --n_agents={args.n_agents}: need >= 1 and >= 2")
    sensing = checkpoints.read_config(args.workdir).world.get("goal_sensing", "nearest")
    world = WorldParams(n_agents=args.n_agents, density=args.density, goal_sensing=sensing)
    keys = jax.random.split(jax.random.PRNGKey(0), args.sims)
    runs = {
        "GNN": trained.load_policy(args.workdir),
        "LSAP": policies.baseline("lsap", world),
    }
    trajs = {
        name: jax.jit(lambda k, p=p: rollout_batch(p, k, world, record_positions=True))(keys)
        for name, p in runs.items()
    }
    gnn = trajs["GNN"]
    idle = idle_robots(np.asarray(gnn.positions), np.asarray(gnn.goals), world)
    coverage = {name: np.asarray(t.coverage).mean(0) for name, t in trajs.items()}
    summary = {
        "c(T)": float(coverage["GNN"][-1]),
        "idle robots per simulation": len(idle["speed"]) / args.sims,
        "idle speed, median (m/s)": float(np.median(idle["speed"])) if idle["speed"].size else 0.0,
        f"net displacement in the last {TAIL} steps, median (m)": _median(idle["net"]),
        f"path length in the last {TAIL} steps, median (m)": _median(idle["path"]),
        "share with a free goal among the k observed": _mean(idle["free_seen"]),
        "nearest free goal, median (m)": _median(idle["free_distance"]),
    }
    for name, value in summary.items():
        print(f"{name}: {value:.3f}")
    _figure(coverage, np.asarray(gnn.positions[0]), np.asarray(gnn.goals[0]), world, args.out)
    print(f"wrote {args.out}")
    return summary


def _median(values: np.ndarray) -> float:
    return float(np.median(values)) if values.size else float("nan")


def _mean(values: np.ndarray) -> float:
    return float(np.mean(values)) if values.size else float("nan")


def _figure(coverage: dict, positions, goals, world: WorldParams, path: str) -> None:
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4.5), dpi=120)
    t = np.arange(len(coverage["GNN"])) * world.dt
    for name, color in (
        ("GNN", charts.policy_color("gnn_apg")),
        ("LSAP", charts.policy_color("lsap")),
    ):
        left.plot(t, coverage[name], color=color, label=name)
    left.set(xlabel="time (s)", ylabel="coverage c(t)", ylim=(0, 1.02), title="mean coverage")
    left.legend(loc="lower right")
    d = np.linalg.norm(positions[-1][:, None] - goals[None], axis=-1)
    within = d < world.coverage_radius
    idle, free = ~within.any(1), ~within.any(0)
    right.scatter(*goals[~free].T, s=30, marker="s", color="0.75", label="covered goal")
    right.scatter(
        *goals[free].T, s=40, marker="s", facecolors="none", edgecolors="red", label="free goal"
    )
    right.scatter(*positions[-1][~idle].T, s=8, color="0.3", label="robot on a goal")
    for i in np.flatnonzero(idle):
        right.plot(*positions[-TAIL - 1 :, i].T, color="tab:orange", lw=0.8)
    right.scatter(
        *positions[-1][idle].T,
        s=14,
        color="tab:orange",
        label=f"idle robot (path of the last {TAIL} steps)",
    )
    right.set(
        xlim=(0, world.width),
        ylim=(0, world.width),
        aspect="equal",
        xlabel="x (m)",
        ylabel="y (m)",
        title=f"one world at t = T, N = {world.n_agents}",
    )
    right.legend(loc="upper center", bbox_to_anchor=(0.5, -0.15), fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


if __name__ == "__main__":
    main()
