"""TD3 fine-tuning of the imitation-learned actor (§III-C): its `td3` block (`params`), its
learner (`learner`), and its registration."""

from umpjax.learning import stages
from umpjax.learning.td3.learner import make_td3
from umpjax.learning.td3.params import TD3Params

STAGE = stages.register(stages.StageSpec("td3", TD3Params, make_td3, "il", "GNN (TD3)", 1))
