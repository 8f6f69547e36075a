"""benchmarks/profile_ops.py reads each dot's flops from the compiled HLO, wherever XLA:CPU
put the dot (its own emitter, or a YNNPACK fusion with its neighbours)."""

import os
import sys

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), "benchmarks"))
from profile_ops import group_of, hlo_ops  # noqa: E402


def test_every_dot_of_a_compiled_program_counts_2mnk_flops():
    x = jnp.ones((16, 8))
    w = jnp.ones((8, 4))
    g = jnp.ones((16, 4))

    def program(x, w, g):  # a forward dot with its activation, and a weight gradient's
        return jax.nn.leaky_relu(x @ w), x.T @ g

    ops = hlo_ops(jax.jit(program).lower(x, w, g).compile().as_text())
    flops = sorted(op["flops"] for op in ops.values() if op["flops"])
    assert flops == [2 * 16 * 4 * 8, 2 * 8 * 4 * 16]
    for name, op in ops.items():
        if op["flops"]:
            assert group_of(name, op).startswith("dots: ")


def test_ops_outside_a_dot_go_to_their_network_module_and_direction_or_their_kind():
    op = {"op_name": "transpose(jvp(Actor))/gnn/layer_3/filter/messages/scatter-add", "flops": 0}
    assert group_of("wrapped_scatter.2", op) == "backward: gnn/layer_#/filter/messages"
    op = {"op_name": "jvp(Actor)/gnn/layer_0/mlp/jit(leaky_relu)/select_n", "flops": 0}
    assert group_of("multiply_select_fusion", op) == "forward: gnn/layer_#/mlp"
    assert group_of("copy.12", {"op_name": "", "flops": 0}) == "copy"
    op = {"op_name": "jit(_auction_flat)/while/body/while/body/reduce_min", "flops": 0}
    assert group_of("wrapped_reduce.3", op) == "wrapped_reduce (reduce_min)"
