"""The math layer: normal-gamma model, priors, likelihoods, task posteriors, novelty tests, the localizer, similarity.

Pure functions over NamedTuple pytrees (jax and numpyro.distributions only);
the modules, from the bottom up:

========================  ===========================================================
:mod:`.checks`            eager argument checks of the public functions
:mod:`.normal_gamma`      the normal-gamma reward model: statistics, update, marginals
:mod:`.likelihoods`       per-key terms and log-likelihoods of every method
:mod:`.priors`            subjective, within-task, across-library and novel-task priors
:mod:`.task_posterior`    posteriors over tasks, and with the novel task
:mod:`.novelty`           the novelty test and its corrections
:mod:`.localizer`         the anytime localizer, ``O(n_tasks)`` per reward
:mod:`.similarity`        the BTLT distance between tasks
========================  ===========================================================
"""

from btlt_ppl.inference.likelihoods import (
    STATISTICS,
    LibraryTables,
    btlt_log_likelihood,
    generative_log_likelihood,
    mse_distance,
    novel_log_likelihood,
    trivial_bayes_log_likelihood,
)
from btlt_ppl.inference.localizer import METHODS, POSTERIOR_METHODS, Localizer, LocalizerState
from btlt_ppl.inference.normal_gamma import (
    NormalGamma,
    RewardStats,
    add_reward,
    empty_stats,
    log_gamma_half_ratio,
    log_marginal_likelihood,
    log_predictive_density,
    mean_marginal,
    mean_variance,
    merge_stats,
    posterior,
    precision_mean,
    precision_variance,
    predictive,
    reward_stats,
    sample_reward_stats,
    variance_mean,
)
from btlt_ppl.inference.novelty import CORRECTIONS, NoveltyResult, novelty_test
from btlt_ppl.inference.priors import (
    across_library_prior,
    novel_task_prior,
    subjective_prior,
    task_frequency_log_prior,
    within_task_prior,
)
from btlt_ppl.inference.similarity import (
    distance_matrix,
    evidence_rate,
    informativeness,
    target_distances,
    task_distance,
)
from btlt_ppl.inference.task_posterior import log_task_posterior, novelty_posterior, task_posterior

__all__ = [
    "CORRECTIONS",
    "METHODS",
    "POSTERIOR_METHODS",
    "STATISTICS",
    "LibraryTables",
    "Localizer",
    "LocalizerState",
    "NormalGamma",
    "NoveltyResult",
    "RewardStats",
    "across_library_prior",
    "add_reward",
    "btlt_log_likelihood",
    "distance_matrix",
    "empty_stats",
    "evidence_rate",
    "variance_mean",
    "generative_log_likelihood",
    "informativeness",
    "log_gamma_half_ratio",
    "log_marginal_likelihood",
    "log_predictive_density",
    "log_task_posterior",
    "mean_marginal",
    "mean_variance",
    "merge_stats",
    "mse_distance",
    "novel_log_likelihood",
    "novel_task_prior",
    "novelty_posterior",
    "novelty_test",
    "posterior",
    "precision_mean",
    "precision_variance",
    "predictive",
    "reward_stats",
    "sample_reward_stats",
    "subjective_prior",
    "target_distances",
    "task_distance",
    "task_frequency_log_prior",
    "task_posterior",
    "trivial_bayes_log_likelihood",
    "within_task_prior",
]
