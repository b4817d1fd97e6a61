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

__version__ = "0.1.0"

__all__ = [
    "NormalGamma",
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
