"""`train.py` whose IL chunks after the first run `SLOW_SECONDS` longer, run as a subprocess
by tests/test_training.py, which interrupts it there:

    python tests/slow_chunk.py --config=tests/tiny_configs.py --workdir=DIR ...

The stage's own compiled chunk, then, inside the same compiled call, a host callback that
sleeps (a long chunk that costs no CPU) once the chunk ends past epoch 1.
"""

import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from umpjax import commands  # noqa: E402
from umpjax.learning import stages  # noqa: E402

SLOW_SECONDS = 60.0


def _sleep(epoch) -> jnp.ndarray:
    if int(epoch) > 1:
        time.sleep(SLOW_SECONDS)
    return jnp.float32(0.0)


def _slow(make):
    def slow_make(params, name):
        learner = make(params, name)

        def train_chunk(state, epochs: int):
            state, metrics = learner.train_chunk(state, epochs)
            slept = jax.pure_callback(_sleep, jax.ShapeDtypeStruct((), jnp.float32), state.epoch)
            return state, {**metrics, "loss": metrics["loss"] + slept}

        chunk = jax.jit(train_chunk, static_argnums=1, donate_argnums=0)
        return learner._replace(train_chunk=chunk)

    return slow_make


if __name__ == "__main__":
    stages.make_stage = _slow(stages.make_stage)
    commands.train()
