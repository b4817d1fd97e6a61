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
# # 2. Task localization in the grid world
#
# An agent has learned a **library** of tasks in one grid world: same cells,
# same moves, same slip, different goal rewards. It is dropped into a task and
# must say *which* library task it is in, from the rewards it sees while it
# wanders, before it has learned anything. This notebook compares three ways of
# deciding (Carroll & Seppi 2004):
#
# * **Trivial Bayes** scores every single reward as if it were normal;
# * **BTLT** scores the *mean* reward of every visited state-action pair with a
#   Student-t law justified by the central limit theorem;
# * **MSE** picks the task whose mean rewards are closest (no probabilities).
#
# The paper's claim: under slip, single rewards are not normal, so Trivial Bayes
# swings erratically while BTLT converges.

# %% [markdown]
# ## Sizes
#
# Small grid, few tasks, few steps: enough to see the behaviour in under two
# minutes. **Increase these for real runs** (the paper: a 10 x 10 grid, 14
# tasks, thousands of steps; `btlt_ppl.paper_figures` reproduces its figures).

# %%
import os

SMALL = os.environ.get("BTLT_NOTEBOOK_SMALL") == "1"
WIDTH = HEIGHT = 5 if SMALL else 10
NUM_TASKS = 6 if SMALL else 14
SAMPLES_PER_PAIR = 1000 if SMALL else 10_000  # how thoroughly each library task is learned
NUM_STEPS = 400 if SMALL else 3000  # world steps of random exploration
NUM_SEEDS = 6 if SMALL else 20  # independent agents
SLIPS = (0.0, 0.05)  # world randomness: 0 (normal rewards) and 5 % (mixtures)
TARGET = 0  # the library task the agent is dropped into

# %%
import jax
import matplotlib.pyplot as plt
import numpy as np
from btlt_ppl.validation.libraries import four_corner_library
from scipy import stats

from btlt_ppl.envs.grid import FORWARD
from btlt_ppl.learning.library import sample_pair_rewards
from btlt_ppl.learning.rollout import run_localization

# Notebooks are entry points: they choose the precision (the library respects it).
jax.config.update("jax_enable_x64", True)

libraries = {
    slip: four_corner_library(
        slip=slip,
        num_tasks=NUM_TASKS,
        samples_per_pair=SAMPLES_PER_PAIR,
        width=WIDTH,
        height=HEIGHT,
    )
    for slip in SLIPS
}
world = libraries[SLIPS[0]].world
print(world)

# %% [markdown]
# ## Why slip makes rewards non-normal
#
# Moving forward, the agent lands on the intended cell with probability
# $1 - \mathrm{slip}$, and one cell to either side (heading $\pm 45°$) with
# probability $\mathrm{slip}/2$ each. Hitting a wall costs $-3$. Take the agent
# on the top row facing east: straight ahead is free, but a slip to the
# north-east hits the wall. Its reward is $0$ with probability
# $1 - \mathrm{slip}/2$ and $-3$ with probability $\mathrm{slip}/2$: two spikes,
# nothing like a bell curve.
#
# The **mean** of $n$ such rewards, though, is close to normal once $n$ is
# moderate (the central limit theorem), with variance $S^2/n$. BTLT uses this:
# given library task $i$, the target's mean reward at a pair has (integrating
# the unknown variance) a Student-t law with $2\alpha_i$ degrees of freedom,
# location $\theta_i$ and scale $\sqrt{\beta_i/(\alpha_i n_k)}$:
#
# $$
# \log P(\bar r_k \mid T_i) = \sum_{(s,a):\, n_k \ge 1}
# \log t_{2\alpha_i}\!\Big(\theta_k;\ \theta_i, \sqrt{\beta_i / (\alpha_i n_k)}\Big).
# $$

# %%
slip = SLIPS[-1]
library = libraries[slip]
pair_state = int(world.encode(2, HEIGHT - 1, 2))  # x = 2, top row, heading east (index 2)
rewards = sample_pair_rewards(jax.random.key(0), world, library.task(TARGET), 3000)
rewards = np.asarray(rewards[pair_state, FORWARD])
n = 30
means = rewards[: len(rewards) // n * n].reshape(-1, n).mean(axis=1)

fig, (ax_r, ax_m) = plt.subplots(1, 2, figsize=(9, 3.2))
values, counts = np.unique(rewards, return_counts=True)
ax_r.bar(values, counts / counts.sum(), width=0.3)
ax_r.set(xlabel="single reward", ylabel="frequency", title=f"one reward (slip {slip:g})")
grid = np.linspace(means.min() - 0.2, means.max() + 0.2, 200)
ax_m.hist(means, bins=15, density=True, alpha=0.5, label=f"mean of {n}")
ax_m.plot(
    grid, stats.norm(rewards.mean(), rewards.std() / np.sqrt(n)).pdf(grid), label="CLT normal"
)
ax_m.set(xlabel=f"mean of {n} rewards", title="the mean is near-normal")
ax_m.legend()
fig.tight_layout()
plt.show()

# %% [markdown]
# Left: the single rewards of that pair, a spike at 0 and a small one at $-3$.
# Right: means of 30 of them are already roughly bell-shaped around the true
# mean (still a little skewed: the CLT is an approximation that improves with
# $n$). Trivial Bayes instead scores each $-3$ under a normal whose variance was
# fitted to mostly zeros, so a single rare reward moves its answer a lot.

# %% [markdown]
# ## Localizing
#
# Each agent explores at random in task `TARGET`; after every world step we
# record every method's belief. Thin lines are individual agents. BTLT scores
# the sample mean $\bar r_k$ of every visited pair (the default).

# %%
runs = {
    slip: run_localization(lib, None, TARGET, NUM_STEPS, NUM_SEEDS, key=jax.random.key(1))
    for slip, lib in libraries.items()
}

fig, axes = plt.subplots(2, 2, figsize=(9, 5.5), sharex=True, sharey=True)
for row, (slip, ds) in zip(axes, runs.items()):
    for ax, method in zip(row, ("btlt", "trivial_bayes")):
        ax.plot(ds.step, ds[method].isel(task=TARGET).T, lw=0.8, alpha=0.7)
        ax.set(title=f"{method}, slip {slip:g}", ylim=(-0.02, 1.02))
for ax in axes[:, 0]:
    ax.set(ylabel="P(true task)")
for ax in axes[1]:
    ax.set(xlabel="world steps")
fig.tight_layout()
plt.show()

# %% [markdown]
# How to read it: a good method climbs to $P(\text{true task}) = 1$ and stays
# there. Jumps happen when a *key sample* arrives, typically the first reward
# from a goal, which tells the tasks apart (the paper's figure 3 shows the same
# sudden convergence). At slip 0 every reward is normal and Trivial Bayes is the
# exact likelihood, so both methods should behave. Under slip, watch for Trivial
# Bayes lines that shoot to 1 and then collapse: it is *over-confident* about
# each reward, so a single surprising one flips its answer. The table counts
# those flips ("swings" of the most probable task) and the final answers.


# %%
def swings(probs):
    """Per agent, how often the most probable task changes."""
    best = probs.argmax("task").values
    return (best[:, 1:] != best[:, :-1]).sum(axis=1)


print(f"{'slip':>5} {'method':>14} {'mean swings':>12} {'final P(true)':>14} {'right at end':>12}")
for slip, ds in runs.items():
    for method in ("btlt", "trivial_bayes"):
        final = ds[method].isel(step=-1)
        right = (final.argmax("task") == TARGET).mean().item()
        print(
            f"{slip:5g} {method:>14} {swings(ds[method]).mean():12.1f} "
            f"{final.isel(task=TARGET).mean().item():14.2f} {right:12.0%}"
        )
    mse_right = (ds.mse_best.isel(step=-1) == TARGET).mean().item()
    print(f"{slip:5g} {'mse':>14} {'-':>12} {'-':>14} {mse_right:12.0%}")

# %% [markdown]
# MSE has no probabilities, only an answer; it gets there too, but cannot say how
# sure it is, nor that a task is not in the library at all (notebook 3).
#
# ## Which number BTLT scores
#
# The Student-t of BTLT is the law of the *sample mean* $\bar r_k$ of $n_k$
# rewards given task $i$: $t_{2\alpha_i}(\theta_i, \sqrt{\beta_i/(\alpha_i n_k)})$.
# Read literally, the paper scores the target's *posterior mean*
# $\theta_k = (\tau_0\theta_0 + n_k\bar r_k)/(\tau_0 + n_k)$ instead, under a
# prior of $\tau_0$ pseudo-observations at the library average $\theta_0$. That
# number is pulled toward $\theta_0$, and the pull is not in the Student-t. One
# reward shows what goes wrong: the target steps into task 1's goal cell and
# gets 0. Every other task predicts exactly 0 there, so the 0 is evidence
# *against* task 1.

# %%
from btlt_ppl.learning.rollout import make_localizer

post = libraries[SLIPS[-1]].posterior
theta = post.theta.reshape(NUM_TASKS, -1)
others = np.delete(theta, 1, axis=0)
# The move into task 1's goal: only task 1 pays there, every other task exactly 0.
goal_move = int(np.argmax(np.where(np.abs(others).max(axis=0) < 1e-3, theta[1], -np.inf)))
for statistic in ("sample_mean", "posterior_mean"):
    localizer = make_localizer(libraries[SLIPS[-1]], statistic=statistic)
    state = localizer.update(localizer.init(), goal_move, 0.0)
    print(f"{statistic:>15}: P(task 1 | one reward of 0) = {float(localizer.posterior(state)[1]):.3g}")

# %% [markdown]
# Scoring the sample mean, the 0 rules task 1 out; scoring the shrunk posterior
# mean, the pulled value is impossible under the tasks that predict exactly 0,
# and task 1 "wins". The sample mean does not depend on the target's prior at
# all; the literal reading does, as the run below shows. The validation suites
# measure both side by side (`statistic="posterior_mean"` keeps the paper's
# reading available).

# %%
library = libraries[SLIPS[-1]]
print(f"{'statistic':>15} {'prior_tau':>10} {'final P(true)':>14} {'right at end':>12}")
for statistic, prior_tau in (("sample_mean", "moment"), ("posterior_mean", 0.01), ("posterior_mean", "moment")):
    ds = run_localization(
        library, None, TARGET, NUM_STEPS, NUM_SEEDS, key=jax.random.key(1),
        prior_tau=prior_tau, statistic=statistic,
    )
    final = ds.btlt.isel(step=-1)
    right = (final.argmax("task") == TARGET).mean().item()
    print(f"{statistic:>15} {prior_tau!s:>10} {final.isel(task=TARGET).mean().item():14.2f} {right:12.0%}")

# %% [markdown]
# At these small sizes the numbers are noisy, and BTLT does not win every run
# under slip: with pair keys, a pair seen once next to a wall or a goal is far
# from its CLT limit. The slip validation suite (`validation/slip.py`) measures
# the claim at full size, over many seeds and slips, and shows that keying the
# statistics by the observed transition removes the mixtures.
