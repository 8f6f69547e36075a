"""Several seeds of one stage trained side by side (`run.num_seeds` = S > 1, docs/design.md
§19): their learner states stacked on a leading seed axis, every chunk one compiled `vmap`
of the stage's chunk, and each seed's slice of a stacked tree for its checkpoint and log.
With one seed nothing is stacked."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from umpjax.runtime import devices


def stack(trees: list):
    """The trees (one per seed) stacked on a leading seed axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def slice_seed(tree, index: int | None):
    """Seed `index`'s slice of a stacked tree; the tree itself for None (one seed)."""
    return tree if index is None else jax.tree.map(lambda x: x[index], tree)


@dataclasses.dataclass(frozen=True)
class Seeds:
    """The seeds `first`, `first` + 1, ... of a run, one per entry of `dirs`, each seed's
    workdir (`checkpoints.seed_workdirs`)."""

    first: int
    dirs: tuple[str, ...]

    @property
    def count(self) -> int:
        return len(self.dirs)

    @property
    def numbers(self) -> range:
        """The seeds themselves."""
        return range(self.first, self.first + self.count)

    @property
    def index(self) -> list[int | None]:
        """Each seed's slice of a stacked tree (`slice_seed`): [None] for one seed."""
        return [None] if self.count == 1 else list(range(self.count))

    def init(self, learner, keys: list, init_actor_params) -> list:
        """Each seed's initial learner state, from its key and its slice of the (stacked)
        `init_actor_params`."""
        return [
            learner.init(key, slice_seed(init_actor_params, s)) for key, s in zip(keys, self.index)
        ]

    def stack(self, states: list):
        """The seeds' states as one (stacked for several), replicated on every device:
        each chunk splits its batches (docs/design.md §19)."""
        return devices.replicated(states[0] if self.count == 1 else stack(states))

    def chunk(self, train_chunk):
        """The stage's `train_chunk(state, epochs)` over the stacked state: itself for one
        seed, else one compiled program for all seeds (a `vmap` of it)."""
        if self.count == 1:
            return train_chunk

        def seeds_chunk(state, epochs: int):
            return jax.vmap(lambda s: train_chunk(s, epochs))(state)

        return jax.jit(seeds_chunk, static_argnums=1, donate_argnums=0)

    def rows(self, epoch: int, epochs: int, metrics: dict) -> list[list[dict]]:
        """Each seed's rows of the chunk of `epochs` after `epoch`: {'epoch', metric: float}
        per epoch, the metrics in name order."""
        out = []
        for s in self.index:
            seed_metrics = slice_seed(metrics, s)
            rows = []
            for i in range(epochs):
                row = {"epoch": epoch + i + 1}
                row.update(
                    {name: float(np.asarray(v)[i]) for name, v in sorted(seed_metrics.items())}
                )
                rows.append(row)
            out.append(rows)
        return out
