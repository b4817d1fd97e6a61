"""btlt_ppl: the Bayesian Task Localization Technique with NumPyro and JAX.

Reference implementation of Carroll & Seppi, "A Bayesian Technique for Task
Localization in Multiple Goal Markov Decision Processes" (ICMLA 2004). The top
level holds the everyday workflow; the layers hold the rest:

- :mod:`btlt_ppl.inference`: the math (normal-gamma model, priors, likelihoods,
  task posteriors, novelty tests, the anytime localizer, similarity);
- :mod:`btlt_ppl.envs`: the grid world, its exact model, reward keys, the
  Gymnasium environment and the task suites;
- :mod:`btlt_ppl.learning`: task libraries, agents, localization episodes, transfer;
- :mod:`btlt_ppl.models`: the NumPyro programs;
- :mod:`btlt_ppl.validation` and :mod:`btlt_ppl.paper_figures`: the evidence;
- :mod:`btlt_ppl.testing`: calibration assertions for users' own tests.

The library code respects the caller's JAX precision; the CLI, the validation
runners and the tests turn on float64.
"""

import importlib as _importlib
import warnings as _warnings

# _numpyro_import loads NumPyro whole before any module imports its submodules.
from btlt_ppl import _compat, _numpyro_import, _threefry  # noqa: F401
from btlt_ppl.envs import GridWorld, GridWorldEnv  # registers btlt/GridWorld-v0 with Gymnasium
from btlt_ppl.envs.grid import EnvParams
from btlt_ppl.envs.suites import TaskSuite, four_corner_suite, single_goal_suite, two_goal_suite
from btlt_ppl.inference.normal_gamma import NormalGamma, RewardStats, posterior, reward_stats
from btlt_ppl.learning.library import TaskLibrary, build_library
from btlt_ppl.learning.rollout import make_localizer, replay, run_localization

_compat.install()
_threefry.install()  # XLA:CPU lowers Threefry unrolled: the same bits, a faster rollout

__version__ = "0.1.0"

__all__ = [
    "EnvParams",
    "GridWorld",
    "GridWorldEnv",
    "NormalGamma",
    "RewardStats",
    "TaskLibrary",
    "TaskSuite",
    "build_library",
    "four_corner_suite",
    "make_localizer",
    "posterior",
    "replay",
    "reward_stats",
    "run_localization",
    "single_goal_suite",
    "two_goal_suite",
]

#: Names of btlt_ppl 0.1's flat namespace that moved to a layer: name -> module.
_MOVED = {
    **{
        name: "btlt_ppl.inference"
        for name in (
            "Localizer",
            "LocalizerState",
            "NoveltyResult",
            "across_library_prior",
            "add_reward",
            "btlt_log_likelihood",
            "empty_stats",
            "log_task_posterior",
            "mean_marginal",
            "mean_variance",
            "merge_stats",
            "mse_distance",
            "novel_log_likelihood",
            "novel_task_prior",
            "novelty_posterior",
            "novelty_test",
            "precision_mean",
            "precision_variance",
            "predictive",
            "subjective_prior",
            "task_distance",
            "task_frequency_log_prior",
            "task_posterior",
            "trivial_bayes_log_likelihood",
            "within_task_prior",
        )
    },
    "EnvState": "btlt_ppl.envs.grid",
}
#: Names of btlt_ppl 0.1 that moved and were renamed: old name -> (module, new name).
_RENAMED = {"expected_variance": ("btlt_ppl.inference", "variance_mean")}


def __getattr__(name):
    if name in _MOVED:
        _warnings.warn(
            f"btlt_ppl.{name} is deprecated and goes away in the next release; "
            f"use {_MOVED[name]}.{name}",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(_importlib.import_module(_MOVED[name]), name)
    if name in _RENAMED:
        module, new = _RENAMED[name]
        _warnings.warn(
            f"btlt_ppl.{name} is deprecated and goes away in the next release; use {module}.{new}",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(_importlib.import_module(module), new)
    raise AttributeError(f"module 'btlt_ppl' has no attribute {name!r}")
