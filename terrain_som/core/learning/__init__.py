"""Online learning: pairing costs with walked cells, the durable trail, the SOM schedule.

- :mod:`.pairing`: footprint sweep snapshots -> training descriptors of a gait cycle;
- :mod:`.ordering`: poses, features and gait costs put into one stamp order;
- :mod:`.trail`: the append-only, CRC-checked trail of descriptors;
- :mod:`.schedule`: refit points and ``reconstruct(trail)``, the model the learner reaches;
- :mod:`.state`: the state directory (trail, model, learner.json) and when to trust it;
- :mod:`.learner`: :class:`OnlineLearner`, all of it together, thread-safe, with its
  refit worker (:mod:`.refit`) and terrain-type keeper (:mod:`.type_keeper`).
"""

from terrain_som.core.learning.learner import OnlineLearner
from terrain_som.core.learning.ordering import CycleOutcome, InputOrder, PairedCycle
from terrain_som.core.learning.pairing import Pairing, PoseOutcome
from terrain_som.core.learning.schedule import last_refit_point, reconstruct, refit_seed
from terrain_som.core.learning.trail import TrailError, TrailStore
from terrain_som.core.som.settings import SomSettings

__all__ = [
    'CycleOutcome',
    'InputOrder',
    'OnlineLearner',
    'PairedCycle',
    'Pairing',
    'PoseOutcome',
    'SomSettings',
    'TrailError',
    'TrailStore',
    'last_refit_point',
    'reconstruct',
    'refit_seed',
]
