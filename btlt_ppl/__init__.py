"""btlt_ppl: the Bayesian Task Localization Technique with NumPyro and JAX.

Reference implementation of Carroll & Seppi, "A Bayesian Technique for Task
Localization in Multiple Goal Markov Decision Processes" (ICMLA 2004). The
library code respects the caller's JAX precision; the CLI, the validation
runners and the tests turn on float64.
"""

from btlt_ppl.normal_gamma import (
    NormalGamma,
    RewardStats,
    add_reward,
    empty_stats,
    expected_variance,
    mean_marginal,
    mean_variance,
    merge_stats,
    posterior,
    precision_mean,
    precision_variance,
    predictive,
    reward_stats,
)
from btlt_ppl.priors import (
    across_library_prior,
    subjective_prior,
    task_frequency_log_prior,
    within_task_prior,
)

from btlt_ppl.localize import (
    Localizer,
    LocalizerState,
    NoveltyResult,
    btlt_log_likelihood,
    log_task_posterior,
    mse_distance,
    novel_log_likelihood,
    novel_task_prior,
    novelty_posterior,
    novelty_test,
    task_posterior,
    trivial_bayes_log_likelihood,
)
from btlt_ppl.envs import GridWorld, GridWorldEnv  # registers btlt/GridWorld-v0 with Gymnasium
from btlt_ppl.envs.grid import EnvParams, EnvState
from btlt_ppl.envs.suites import TaskSuite, four_corner_suite, single_goal_suite, two_goal_suite
from btlt_ppl.library import TaskLibrary, build_library
from btlt_ppl.rollout import make_localizer, replay, run_localization
from btlt_ppl.similarity import task_distance

__version__ = "0.1.0"

__all__ = [
    "EnvParams",
    "EnvState",
    "GridWorld",
    "GridWorldEnv",
    "Localizer",
    "LocalizerState",
    "NormalGamma",
    "NoveltyResult",
    "TaskLibrary",
    "TaskSuite",
    "btlt_log_likelihood",
    "build_library",
    "four_corner_suite",
    "log_task_posterior",
    "make_localizer",
    "mse_distance",
    "novel_log_likelihood",
    "novel_task_prior",
    "novelty_posterior",
    "novelty_test",
    "replay",
    "run_localization",
    "single_goal_suite",
    "task_distance",
    "task_posterior",
    "trivial_bayes_log_likelihood",
    "two_goal_suite",
    "RewardStats",
    "across_library_prior",
    "add_reward",
    "empty_stats",
    "expected_variance",
    "mean_marginal",
    "mean_variance",
    "merge_stats",
    "posterior",
    "precision_mean",
    "precision_variance",
    "predictive",
    "reward_stats",
    "subjective_prior",
    "task_frequency_log_prior",
    "within_task_prior",
]
