"""The learning layer: task libraries and their file format, agents and policies, localization episodes, transfer.

========================  ===========================================================
:mod:`.library`           ``TaskLibrary``, ``build_library``, the netCDF file format
:mod:`.agents`            value iteration, epsilon-greedy Q-learning, policies
:mod:`.rollout`           ``run_localization``: episodes in one jitted scan, ``replay``
:mod:`.transfer`          localize, choose a source task, learn from its Q-values
:mod:`.clustering`        hierarchical clustering of tasks by their BTLT distance
========================  ===========================================================
"""

from btlt_ppl.learning.library import TaskLibrary, build_library
from btlt_ppl.learning.rollout import POLICIES, make_localizer, replay, run_localization

__all__ = ["POLICIES", "TaskLibrary", "build_library", "make_localizer", "replay", "run_localization"]
