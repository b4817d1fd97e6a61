# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 3. Novelty: is the task in the library at all?
#
# Probabilities over library tasks always sum to one, so BTLT will happily
# name *some* library task even when the agent is in a task it has never met.
# The paper's answer (*adaptability*) is a test: let $g$ be the most probable
# library task; for every pair with at least `min_samples` rewards, compare the
# target's sample mean $\bar r_k$ with task $g$'s mean, against the variance of
# their difference,
#
# $$
# z = \frac{\bar r_k - E[M_g]}{\sqrt{E[S_k^2]/n_k + \mathrm{Var}[M_g]}},
# \qquad E[S^2] = \frac{\beta}{\alpha - 1}, \quad \mathrm{Var}[M] = \frac{\beta}{\tau(\alpha - 1)},
# $$
#
# where $E[S_k^2]$ is the target's reward variance estimated from its own
# rewards under its prior, and declare the task **novel** when some
# $|z| > \Phi^{-1}((1 + c)/2)$ for a confidence $c$. (The paper writes the
# target's posterior mean $E[M_k]$ and $\mathrm{Var}[M_k]$ in place of $\bar r_k$
# and $E[S_k^2]/n_k$; under a strong target prior that version rejects even data
# that match task $g$ exactly, because $E[M_k]$ stays near the prior mean while
# its variance shrinks. `statistic="posterior_mean"` keeps it available.) The paper uses $c = 0.95$ and ignores pairs with 6 or fewer
# samples (`min_samples = 7`), and reports that results were very sensitive to
# both. This notebook shows why.

# %% [markdown]
# ## Sizes
#
# **Increase these for real runs**: more agents make the rates below precise
# (with 8 agents a rate is only known to about $\pm 0.3$).

# %%
import os

SMALL = os.environ.get("BTLT_NOTEBOOK_SMALL") == "1"
WIDTH = HEIGHT = 3 if SMALL else 10
NUM_TASKS = 6 if SMALL else 14
SAMPLES_PER_PAIR = 1000 if SMALL else 10_000
NUM_STEPS = 1000 if SMALL else 5000
NUM_SEEDS = 8 if SMALL else 50
SLIP = 0.05
CONFIDENCES = (0.95, 0.99, 0.999)
MIN_SAMPLES = (1, 7)

# %%
import jax
import matplotlib.pyplot as plt
import numpy as np
from btlt_ppl.validation.libraries import four_corner_library

from btlt_ppl.envs.suites import four_corner_suite
from btlt_ppl.learning.rollout import run_localization

jax.config.update("jax_enable_x64", True)

library = four_corner_library(
    slip=SLIP, num_tasks=NUM_TASKS, samples_per_pair=SAMPLES_PER_PAIR, width=WIDTH, height=HEIGHT
)
# A task of the same world and slip (an MGMDP) with freshly drawn goal rewards.
novel_task = four_corner_suite(num_tasks=1, slip=SLIP, key=12345, width=WIDTH, height=HEIGHT).task(
    0
)
targets = {"in library (task 0)": 0, "novel": novel_task}


def localize(target, confidence=0.95, novelty_min_samples=7):
    """NUM_SEEDS random-exploration agents; the same keys for every setting."""
    return run_localization(
        library,
        None,
        target,
        NUM_STEPS,
        NUM_SEEDS,
        key=jax.random.key(2),
        confidence=confidence,
        novelty_min_samples=novelty_min_samples,
    )


# %% [markdown]
# ## The paper's setting over time
#
# With $c = 0.95$ and `min_samples = 7`, the fraction of agents whose task is
# flagged novel, after each world step:

# %%
fig, ax = plt.subplots(figsize=(6, 3.2))
for label, target in targets.items():
    ds = localize(target)
    ax.plot(ds.step, ds.novel.mean("seed"), label=label)
ax.set(xlabel="world steps", ylabel="fraction flagged novel", ylim=(-0.02, 1.02))
ax.legend()
fig.tight_layout()
plt.show()

# %% [markdown]
# Early on nothing is flagged: no pair has 7 rewards yet. Then the novel task
# should be flagged, once a pair whose mean differs from every library task's
# (a goal pair) has enough rewards. For the library task, every flag is a
# **false novelty**. Why do false alarms happen at all? Each tested pair is a
# test at level $1 - c$, and the test is repeated over many pairs and at every
# step: with $m$ independent pairs the chance that at least one exceeds the
# threshold is $1 - c^m$, e.g. $1 - 0.95^{20} \approx 0.64$.
#
# ## Sweeping the confidence and the minimum sample count

# %%
final = {label: np.zeros((len(MIN_SAMPLES), len(CONFIDENCES))) for label in targets}
for label, target in targets.items():
    for i, min_samples in enumerate(MIN_SAMPLES):
        for j, confidence in enumerate(CONFIDENCES):
            ds = localize(target, confidence, min_samples)
            final[label][i, j] = ds.novel.isel(step=-1).mean().item()

fig, axes = plt.subplots(1, 2, figsize=(9, 3.2), sharey=True)
for ax, (label, rates) in zip(axes, final.items()):
    for i, min_samples in enumerate(MIN_SAMPLES):
        ax.plot(CONFIDENCES, rates[i], marker="o", label=f"min_samples = {min_samples}")
    ax.set(xscale="logit", xlabel="confidence c", title=label, ylim=(-0.02, 1.02))
axes[0].set(ylabel=f"flagged novel after {NUM_STEPS} steps")
axes[1].legend()
fig.tight_layout()
plt.show()

# %% [markdown]
# Left, the **false-novelty rate** (lower is better); right, the **detection
# rate** (higher is better). In the small run the novel task is flagged more
# often than the library task, but the library task is flagged far more often
# than $1 - c$ would suggest. Raising $c$ cuts false alarms and detections
# alike; `min_samples = 7` cuts false alarms, and costs detections, because
# fewer pairs are tested at all.
#
# The false alarms have a second cause besides multiplicity, and it is the
# slip again. At a pair next to a wall the reward is $-3$ with probability
# $\mathrm{slip}/2$; seven rewards from it are all $0$ with probability about
# $0.84$ at 5 % slip. Then the target's spread $m_2$ is 0, its
# $\mathrm{Var}[M_k]$ is tiny, and the small, correct gap between its mean 0 and
# the library's $-0.075$ becomes many standard errors. A larger `min_samples`
# helps only once the rare outcome has had a chance to appear: this is the
# paper's observation that too-small samples cause false rejections, and why
# it found the results so sensitive to both settings.
#
# The validation suites (SPEC section 6: confidence-threshold and minimum-sample
# settings) run this sweep at full size and report the false-novelty rate,
# detection rate and detection delay with their Monte-Carlo errors; the
# "beyond the paper" methods (multiplicity corrections across pairs, a Bayesian
# novelty hypothesis) address the $1 - c^m$ inflation directly.
