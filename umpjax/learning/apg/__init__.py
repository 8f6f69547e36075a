"""Fine-tuning by analytic policy gradients through the world (not in the paper): its `apg`
block (`params`), its learner (`learner`), and its registration."""

from umpjax.learning import stages
from umpjax.learning.apg.learner import make_apg
from umpjax.learning.apg.params import APGParams

STAGE = stages.register(stages.StageSpec("apg", APGParams, make_apg, "il", "GNN (APG)", 2))
