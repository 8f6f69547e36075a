"""Imitation learning of the LSAP expert (§III-B): its `il` block (`params`), its learner
(`learner`), and its registration."""

from umpjax.learning import stages
from umpjax.learning.imitation.learner import make_imitation
from umpjax.learning.imitation.params import ILParams

STAGE = stages.register(stages.StageSpec("il", ILParams, make_imitation, None, "GNN (IL)", 0))
