"""A sweep over one config field with paired comparisons: the two shipped policies,
`pretrained/edge` against `pretrained/cpu`, on the same worlds at each density.

    python examples/sweep.py --field=density --values=0.5,1,2,5 --sims=50

Each value is one evaluation of both policies (their own workdir, as `evaluate.py` writes
it); `umpjax.compare` then pairs edge's row with cpu's, simulation by simulation, and
refuses where the worlds differ. Any field of the evaluation config sweeps (`n_agents`,
`scenario`, `k`, ...): `python evaluate.py --help` lists them.
"""

from __future__ import annotations

import argparse
import os

from umpjax import compare
from umpjax.evaluation import evaluation
from umpjax.evaluation.params import EvalParams, default_config
from umpjax.storage import pretrained


def evaluate_at(field: str, value: str, args, name: str) -> tuple[dict, dict]:
    """(results, row) of the shipped policy `name` with `field` set to `value`."""
    config = default_config()
    config.update(policies="gnn_apg", checkpoint=pretrained.path(name), gif=False)
    config.update(num_sims=args.sims, n_agents=args.n_agents, horizon=args.horizon)
    kind = type(config[field])
    config[field] = value == "True" if kind is bool else kind(value)
    workdir = os.path.join(args.workdir, f"{field}={value}", name)
    results = evaluation.evaluate(EvalParams.from_config(config), workdir, log=lambda _: None)
    (row,) = results["rows"]
    return results, row


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--field", default="density")
    parser.add_argument("--values", default="0.5,1,2,5")
    parser.add_argument("--sims", type=int, default=50)
    parser.add_argument("--n_agents", default="100")
    parser.add_argument("--horizon", type=int, default=200)
    parser.add_argument("--workdir", default="runs/sweep")
    args = parser.parse_args(argv)
    if args.field not in default_config():
        parser.error(f"--field={args.field!r}: not an evaluation field; see evaluate.py --help")
    out = []
    for value in args.values.split(","):
        edge, cpu = (evaluate_at(args.field, value, args, name) for name in ("edge", "cpu"))
        paired = compare.compare(edge, cpu)
        diff, (low, high) = (paired[f"discounted_coverage_paired_{k}"] for k in ("diff", "ci95"))
        print(
            f"{args.field}={value}: edge {edge[1]['discounted_coverage']:.3f}, cpu "
            f"{cpu[1]['discounted_coverage']:.3f}, edge - cpu {diff:+.3f} "
            f"[{low:+.3f}, {high:+.3f}]"
        )
        out.append({"value": value, "edge": edge[1], "cpu": cpu[1], **paired})
    return out


if __name__ == "__main__":
    main()
