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
# # 4. Tracking: tasks that change without warning
#
# The paper assumes that the agent knows when a new task begins. Often it does
# not: the task changes mid-run and only the rewards tell. Make the task index
# a **sticky Markov chain** over the $n$ library tasks and a novel task
# $T_{n+1}$: at each step the target stays with probability $1 - h$, else moves
# to one of the $m = n$ other states uniformly. Given the task, a reward at key
# $k$ follows the library's normal-gamma predictive (a Student-t); a visit to
# the novel task draws fresh per-key means from the across-library prior,
# shared by that visit's rewards.
#
# The exact filter is the forward recursion of this hidden Markov model,
#
# $$
# \bar p_t(j) = (1 - h - h/m)\, p_{t-1}(j) + h/m, \qquad
# p_t(j) \propto \bar p_t(j)\, f_j(r_t),
# $$
#
# $O(n)$ per reward for the library tasks; the novel task's predictive depends
# on when its visit began, so the filter keeps one state per novel *run*
# (entry time) with its own per-key statistics (exact with as many runs as
# rewards; a bounded number of runs in practice).

# %% [markdown]
# ## Sizes
#
# **Increase these for real runs.**

# %%
import os

SMALL = os.environ.get("BTLT_NOTEBOOK_SMALL") == "1"
WIDTH = HEIGHT = 5 if SMALL else 10
NUM_TASKS = 4 if SMALL else 14
SAMPLES_PER_PAIR = 500 if SMALL else 10_000
SEGMENT_STEPS = 250 if SMALL else 1500
SLIP = 0.1
SWITCH_PROB = 1e-3

# %%
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

from btlt_ppl.envs.gym_env import GridWorldEnv
from btlt_ppl.envs.keys import key_index
from btlt_ppl.envs.suites import four_corner_suite
from btlt_ppl.inference.normal_gamma import NormalGamma
from btlt_ppl.inference.tracking import Tracker, forward, switch_log_evidence
from btlt_ppl.inference.tracking_offline import smooth, viterbi
from btlt_ppl.validation.libraries import four_corner_library
from btlt_ppl.validation.tracking import switching_rollout

jax.config.update("jax_enable_x64", True)

# %% [markdown]
# ## A library and a target that switches
#
# A four-corner library learned with **transition keys** (the statistics keyed by
# $(s, a, s')$, so that given the task every reward is normal: the filter's
# per-reward law is then exactly the world's). The target runs through library
# tasks, a novel task and back, each for `SEGMENT_STEPS` steps; the agent
# follows library greedy policies and never hears of the switches.

# %%
library = four_corner_library(slip=SLIP, num_tasks=NUM_TASKS, samples_per_pair=SAMPLES_PER_PAIR,
                              width=WIDTH, height=HEIGHT, seed=0, reward_key="transition")
novel = four_corner_suite(1, SLIP, key=7, width=WIDTH, height=HEIGHT)
params = jax.tree.map(lambda a, b: jnp.concatenate([jnp.asarray(a), jnp.asarray(b)]), library.tasks, novel.params)
path = [0, NUM_TASKS - 1, NUM_TASKS, 1]  # the last label is the novel task
truth = np.repeat(path, SEGMENT_STEPS)
pair, outcome, reward = switching_rollout(jax.random.key(0), params, jnp.asarray(library.q_values),
                                          jnp.asarray(truth), library.world)
keys = key_index(library.world, "transition", pair, outcome)
posteriors = NormalGamma(*(jnp.asarray(x) for x in library.posterior))
tracker = Tracker.build(posteriors, SWITCH_PROB)  # keeps 512 novel runs, the validated default
final, record = forward(tracker, keys, reward)
print(f"log p(r_1:T) = {float(final.log_evidence):.1f}")

# %% [markdown]
# ## Filtered (online) and smoothed (offline) P(task)
#
# The filter moves to the new task a few goal visits after each switch: between
# goals the tasks' rewards agree (walls and backward moves cost the same in
# every task), so only goal rewards carry evidence. Smoothing looks back from
# later rewards and places the switches earlier; Viterbi gives the single most
# probable path.

# %%
n = tracker.num_tasks
filtered = np.concatenate([np.exp(record.log_prob[:, :n]), np.exp(record.log_prob[:, n:]).sum(1, keepdims=True)], 1)
smoothed = np.asarray(smooth(tracker, record))
best_path = np.asarray(viterbi(tracker, record))
fig, axes = plt.subplots(3, 1, figsize=(10, 6.5), sharex=True, height_ratios=[3, 3, 1])
names = [f"T{j + 1}" for j in range(n)] + ["novel"]
for ax, probs, title in ((axes[0], filtered, "filtered"), (axes[1], smoothed, "smoothed")):
    for j, name in enumerate(names):
        ax.plot(probs[:, j], ls="--" if name == "novel" else "-", label=name)
    ax.set(ylabel=f"P(task), {title}", ylim=(-0.02, 1.02))
axes[0].legend(ncol=5, fontsize="small")
axes[2].step(np.arange(truth.size), truth, where="post", color="black", label="true")
axes[2].step(np.arange(truth.size), best_path, where="post", color="C3", ls=":", label="Viterbi")
axes[2].set(yticks=range(n + 1), yticklabels=names, xlabel="world steps")
axes[2].legend(fontsize="small")
print(f"filtered argmax right at {np.mean(filtered.argmax(1) == truth):.0%} of steps, "
      f"smoothed at {np.mean(smoothed.argmax(1) == truth):.0%}, Viterbi at {np.mean(best_path == truth):.0%}")

# %% [markdown]
# ## Choosing h from the data
#
# The filter's running log marginal likelihood $\log p(r_{1:T} \mid h)$ scores
# every switch probability on a grid at once (one vmapped filter per $h$). The
# target above switches 3 times in `4 * SEGMENT_STEPS` steps.

# %%
grid = jnp.asarray([1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2])
log_ev = np.asarray(switch_log_evidence(tracker, keys, reward, grid))
fig, ax = plt.subplots(figsize=(6, 3.5))
ax.plot(grid, log_ev - log_ev.max(), "o-")
ax.axvline(3 / truth.size, color="grey", ls="--", label="switches / steps")
ax.set(xscale="log", xlabel="h", ylabel="log p(r | h), relative to its max")
ax.legend()
print(f"maximum-likelihood h = {float(grid[log_ev.argmax()]):g}")

# %% [markdown]
# ## The same filter beside a Gymnasium environment
#
# `reset(options={"params": p, "keep_state": True})` switches the environment's
# task without moving the agent. The filter runs one `update` per step,
# reading the transition key from `info["reward_key"]`; it never sees the
# switch.

# %%
env = GridWorldEnv(library.world, jax.tree.map(lambda x: x[0], library.tasks), reward_key="transition")
obs, _ = env.reset(seed=1)
update = jax.jit(tracker.update)
state, probs, rng = tracker.init(), [], np.random.default_rng(0)
for t in range(2 * SEGMENT_STEPS):
    if t == SEGMENT_STEPS:
        obs, _ = env.reset(options={"params": jax.tree.map(lambda x: x[1], library.tasks), "keep_state": True})
    obs, r, terminated, _, info = env.step(int(rng.integers(4)))
    state = update(state, info["reward_key"], r)
    probs.append(np.asarray(tracker.posterior(state)))
    if terminated:
        obs, _ = env.reset()
fig, ax = plt.subplots(figsize=(8, 3))
ax.plot(np.asarray(probs)[:, :2], label=["T1", "T2"])
ax.axvline(SEGMENT_STEPS, color="grey", ls="--", label="the switch")
ax.set(xlabel="env steps", ylabel="P(task)")
ax.legend()
print("final P(task):", np.round(probs[-1], 3))
