r"""Similarity discovery: does the BTLT task distance find known structure? (SPEC section 7).

**The two-centre suite.** Goal means of every four-corner task are drawn
around one of two centres,

.. math::

    c_{0g} \sim \mathcal U(\text{mean\_range}), \qquad
    c_{1g} = c_{0g} \pm \Delta \ \text{(the sign that stays inside the range)}, \qquad
    \mu_{ig} = c_{\ell_i g} + \sigma_c\, \varepsilon_{ig}, \quad \varepsilon_{ig} \sim \mathcal N(0, 1),

with labels :math:`\ell_i` alternating over the tasks (so the clustering
cannot read them off the order), ``separation`` :math:`\Delta`, ``spread``
:math:`\sigma_c` and goal standard deviations drawn from the suite's usual
range. The **structureless** control is the same suite with :math:`\Delta =
0`: its labels are arbitrary.

Two questions, each answered by the BTLT distance
(:func:`~btlt_ppl.inference.similarity.task_distance`, evidence per visit) and by the
MSE distance of the paper's reference [5], :math:`\sum_p (E[M_{ip}] -
E[M_{jp}])^2`:

1. **Learned tasks**: the library's distance matrix, cut by average-linkage
   hierarchical clustering into two clusters, against the labels
   (adjusted Rand index, :func:`adjusted_rand_index`; 1 is exact recovery up to
   the clusters' names).
2. **Partly learned targets**: new tasks of the same centres explore at
   random; after ``checkpoints`` steps each is assigned to the library cluster
   whose tasks are nearest on average, by the informativeness-weighted BTLT
   distance (:func:`~btlt_ppl.learning.transfer.target_distances`) and by MSE over the
   visited pairs (:func:`~btlt_ppl.inference.mse_distance`). The figure of merit
   is the fraction of (target, seed) runs assigned to their own centre.

Gated checks: BTLT recovers the two centres exactly between learned tasks;
partly learned targets are assigned to their centre above chance; and two
negative controls on the structureless suite: its arbitrary labels are not
recovered and its targets are assigned at chance. Recorded, not gated
(``claim_holds``): whether MSE recovers the structure less often than BTLT on
partly learned targets, and settles later.
"""

from __future__ import annotations

import dataclasses
import math
from functools import cache, partial

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr
from matplotlib.figure import Figure
from scipy.cluster.hierarchy import dendrogram
from tqdm.auto import tqdm

from btlt_ppl.envs.grid import GridWorld
from btlt_ppl.envs.suites import DEFAULT_MEAN_RANGE, DEFAULT_STD_RANGE, TaskSuite, stack_tasks
from btlt_ppl.inference import mse_distance
from btlt_ppl.inference.normal_gamma import NormalGamma, RewardStats, posterior
from btlt_ppl.inference.similarity import distance_matrix, target_distances
from btlt_ppl.learning.clustering import cluster_tasks
from btlt_ppl.learning.library import TaskLibrary, build_library
from btlt_ppl.learning.rollout import localization_scan, make_localizer
from btlt_ppl.validation import kit
from btlt_ppl.validation.results import make_result, result_settings
from btlt_ppl.validation.sizes import check_count as _check_count
from btlt_ppl.validation.sizes import resolve_sizes

__all__ = [
    "MEASURES",
    "SIZES",
    "SUITES",
    "TITLE",
    "adjusted_rand_index",
    "describe",
    "draw_dendrogram",
    "library_tree",
    "plot",
    "plot_dendrogram",
    "run",
    "two_centre_library",
    "two_centre_suite",
]

TITLE = "Similarity discovery: the BTLT distance recovers known task clusters, also before a task is learned"

SUITES = ("two_centre", "structureless")
MEASURES = ("btlt", "mse")
#: Exact recovery up to the clusters' names; ARI is 1 only then (1e-9 absorbs rounding).
RECOVERED_ARI = 1 - 1e-9
#: Hoeffding's bound on the mean of per-target rates in [0, 1] is exceeded with
#: probability at most this under chance; it sets the controls' margins.
FALSE_ALARM = 1e-3
#: A difference of rates counts when it exceeds this many standard errors over targets.
MARGIN_SE = 3.0
CLAIMS = ("mse_recovers_less_often_on_partly_learned_targets", "btlt_settles_earlier_than_mse")
LINKAGE = "average"

SIZES = {
    "tiny": {
        "slip": 0.01,
        "width": 5,
        "height": 5,
        "num_per_cluster": 4,
        "separation": 3.0,
        "spread": 0.5,
        "samples_per_pair": 500,
        "num_targets": 16,
        "num_seeds": 4,
        "checkpoints": [25, 50, 100, 200, 400],
    },
    "quick": {
        "slip": 0.01,
        "width": 10,
        "height": 10,
        "num_per_cluster": 6,
        "separation": 3.0,
        "spread": 0.5,
        "samples_per_pair": 10_000,
        "num_targets": 16,
        "num_seeds": 8,
        "checkpoints": [100, 200, 500, 1000, 2000, 5000],
    },
    "paper": {
        "slip": 0.01,
        "width": 10,
        "height": 10,
        "num_per_cluster": 7,
        "separation": 3.0,
        "spread": 0.5,
        "samples_per_pair": 10_000,
        "num_targets": 32,
        "num_seeds": 32,
        "checkpoints": [100, 200, 500, 1000, 2000, 5000, 10_000],
    },
}

# Tags folded into the seed, one per use of randomness.
_CENTRE_TAG, _TASK_TAG, _TARGET_TAG, _LIBRARY_TAG, _EXPLORE_TAG = range(21, 26)


def adjusted_rand_index(labels_a, labels_b) -> float:
    r"""Adjusted Rand index of two partitions (Hubert and Arabie, 1985).

    With the contingency table :math:`n_{uv}` of the two labellings, row sums
    :math:`a_u`, column sums :math:`b_v` and :math:`\binom{\cdot}{2}` counting pairs,

    .. math::

        \mathrm{ARI} = \frac{\sum_{uv} \binom{n_{uv}}{2} - E}{\tfrac12\left[\sum_u \binom{a_u}{2}
        + \sum_v \binom{b_v}{2}\right] - E}, \qquad
        E = \frac{\sum_u \binom{a_u}{2} \sum_v \binom{b_v}{2}}{\binom{n}{2}},

    1 for identical partitions (whatever the labels' names), 0 in expectation
    for independent random ones. Two trivial partitions (one cluster each, or
    all singletons) agree perfectly: 1.

    Raises
    ------
    ValueError
        When the labellings are not 1-D of one length >= 2.
    """
    a, b = np.asarray(labels_a).ravel(), np.asarray(labels_b).ravel()
    if np.ndim(labels_a) != 1 or a.shape != b.shape or a.size < 2:
        raise ValueError(
            f"labels must be two 1-D arrays of one length >= 2; got {np.shape(labels_a)}, {np.shape(labels_b)}"
        )
    _, ia = np.unique(a, return_inverse=True)
    _, ib = np.unique(b, return_inverse=True)
    table = np.zeros((ia.max() + 1, ib.max() + 1))
    np.add.at(table, (ia, ib), 1)
    pairs = lambda x: (x * (x - 1) / 2).sum()
    both, rows, cols = pairs(table), pairs(table.sum(1)), pairs(table.sum(0))
    expected = rows * cols / pairs(np.array([a.size]))
    top = (rows + cols) / 2
    return 1.0 if top == expected else float((both - expected) / (top - expected))


def _centres(key, num_goals: int, separation: float):
    low, high = DEFAULT_MEAN_RANGE
    first = np.asarray(jax.random.uniform(key, (num_goals,), jnp.result_type(float), low, high))
    second = first + separation * np.where(first < (low + high) / 2, 1.0, -1.0)
    return np.stack([first, second])


def _draw_tasks(key, world: GridWorld, centres, labels, spread: float, slip: float):
    key_mean, key_std = jax.random.split(key)
    shape = (len(labels), world.num_goals)
    dtype = jnp.result_type(float)
    mean = centres[labels] + spread * np.asarray(jax.random.normal(key_mean, shape, dtype))
    std = np.asarray(jax.random.uniform(key_std, shape, dtype, *DEFAULT_STD_RANGE))
    return [world.make_params(slip, mean[i], std[i]) for i in range(len(labels))]


def two_centre_suite(
    sizes: dict, seed: int = 0, structureless: bool = False
) -> tuple[TaskSuite, list, np.ndarray]:
    """The library suite, the targets and the targets' labels (module docstring).

    ``sizes`` holds ``width, height, slip, num_per_cluster, separation,
    spread, num_targets``; ``structureless`` sets the separation to 0. The
    library's labels are ``suite.names``' trailing digit, ``i % 2`` for task ``i``.
    """
    world = GridWorld(sizes["width"], sizes["height"], absorbing=True)
    base = jax.random.key(seed)
    separation = 0.0 if structureless else sizes["separation"]
    centres = _centres(jax.random.fold_in(base, _CENTRE_TAG), world.num_goals, separation)
    labels = np.arange(2 * sizes["num_per_cluster"]) % 2
    tasks = _draw_tasks(
        jax.random.fold_in(base, _TASK_TAG), world, centres, labels, sizes["spread"], sizes["slip"]
    )
    names = [f"task_{i:02d}_c{label}" for i, label in enumerate(labels)]
    target_labels = np.arange(sizes["num_targets"]) % 2
    targets = _draw_tasks(
        jax.random.fold_in(base, _TARGET_TAG), world, centres, target_labels, sizes["spread"], sizes["slip"]
    )
    return stack_tasks(world, tasks, names), targets, target_labels


#: The sizes that make a library (the rest are the targets' and the exploration's).
_LIBRARY_SIZES = ("width", "height", "slip", "num_per_cluster", "separation", "spread", "samples_per_pair")


@cache
def _libraries(seed: int, library_sizes: tuple) -> dict[str, TaskLibrary]:
    """Both suites' libraries, learned in one :func:`build_library` call and cached per process.

    One call compiles once for both suites; the cache (as in
    :mod:`btlt_ppl.validation.libraries`) lets the figures and repeated runs
    reuse them.
    """
    sizes = dict(library_sizes, num_targets=0)
    suites = [two_centre_suite(sizes, seed, name == "structureless")[0] for name in SUITES]
    tasks = [suite.task(i) for suite in suites for i in range(suite.num_tasks)]
    # Names are distinct in a library: the joint one prefixes each suite's, its parts take theirs back.
    joint_names = [f"{name}/{task}" for name, suite in zip(SUITES, suites) for task in suite.names]
    joint = stack_tasks(suites[0].world, tasks, joint_names)
    key = jax.random.fold_in(jax.random.key(seed), _LIBRARY_TAG)
    library = build_library(joint, samples_per_pair=sizes["samples_per_pair"], key=key)
    n = suites[0].num_tasks
    return {
        name: dataclasses.replace(library.subset(np.arange(i * n, (i + 1) * n)), names=tuple(suite.names))
        for i, (name, suite) in enumerate(zip(SUITES, suites))
    }


def two_centre_library(sizes: dict, seed: int = 0, structureless: bool = False):
    """:func:`two_centre_suite`'s library learned thoroughly, its labels, targets and target labels."""
    _, targets, target_labels = two_centre_suite(sizes, seed, structureless)
    library = _libraries(seed, tuple((k, sizes[k]) for k in _LIBRARY_SIZES))[
        "structureless" if structureless else "two_centre"
    ]
    labels = np.arange(library.num_tasks) % 2
    return library, labels, targets, target_labels


def _mse_matrix(post: NormalGamma):
    count = jnp.ones_like(post.theta[0])
    return jax.vmap(lambda task: mse_distance(post, task, count))(post)


def library_tree(library: TaskLibrary, measure: str = "btlt", num_clusters: int = 2):
    r"""Distance matrix, cluster labels and scipy linkage of a learned library.

    ``measure="btlt"``: :func:`~btlt_ppl.inference.similarity.distance_matrix` (nats per
    visit, uniform pair weights); ``"mse"``: :math:`\sum_p (\theta_{ip} -
    \theta_{jp})^2`. Average linkage, cut into ``num_clusters``.
    """
    if measure not in MEASURES:
        raise ValueError(f"measure must be one of {MEASURES}; got {measure!r}")
    post = NormalGamma(*(jnp.asarray(x) for x in library.posterior))
    dist = np.asarray(distance_matrix(post) if measure == "btlt" else _mse_matrix(post))
    # Rounding leaves the matrix asymmetric by ~1 ulp; the clustering needs it exact.
    dist = (dist + dist.T) / 2
    labels, tree = cluster_tasks(dist, num_clusters, method=LINKAGE)
    return dist, labels, tree


def _prefix_stats(pairs, rewards, num_steps, num_pairs: int) -> RewardStats:
    """Statistics per flat pair of the first ``num_steps`` rewards (two-pass, grouped by pair)."""
    mask = (jnp.arange(pairs.shape[-1]) < num_steps).astype(rewards.dtype)
    zeros = jnp.zeros(num_pairs, rewards.dtype)
    count = zeros.at[pairs].add(mask)
    mean = zeros.at[pairs].add(mask * rewards) / jnp.maximum(count, 1)
    m2 = zeros.at[pairs].add(mask * (rewards - mean[pairs]) ** 2)
    return RewardStats(count, mean, m2)


@partial(jax.jit, static_argnames=("world", "num_steps"))
def _explore(keys, world, params, localizer, q_values, num_steps):
    """Random exploration of every target (``params`` stacked) by every seed: pairs and rewards ``[t, s, steps]``."""
    one = lambda key, p: localization_scan(key, world, p, localizer, q_values, num_steps)
    rec = jax.vmap(jax.vmap(one, in_axes=(0, None)))(keys, params)
    return rec.pair, rec.reward


@jax.jit
def _target_scores(
    library: NormalGamma, target_prior: NormalGamma, cluster_weights, pairs, rewards, checkpoints
):
    """Mean distance to each library cluster, ``[measure, target, seed, checkpoint, cluster]``."""
    num_pairs = target_prior.theta.shape[0]

    def one(pairs, rewards, num_steps):
        stats = _prefix_stats(pairs, rewards, num_steps, num_pairs)
        btlt = target_distances(library, target_prior, stats)
        mse = mse_distance(library, posterior(target_prior, stats), stats.count)
        return jnp.stack([btlt, mse]) @ cluster_weights

    per_checkpoint = jax.vmap(one, in_axes=(None, None, 0))
    scores = jax.vmap(jax.vmap(per_checkpoint, in_axes=(0, 0, None)), in_axes=(0, 0, None))(
        pairs, rewards, checkpoints
    )
    return jnp.moveaxis(scores, 3, 0)


def _check_sizes(sizes: dict) -> dict:
    out = dict(sizes)
    slip = float(sizes["slip"])
    if not 0 <= slip < 1:
        raise ValueError(f"slip must lie in [0, 1); got {sizes['slip']!r}")
    out["slip"] = slip
    for name in ("width", "height", "num_seeds"):
        out[name] = _check_count(name, sizes[name])
    # Two or more of each: a cluster, a standard error over targets and a sample variance need them.
    for name in ("num_per_cluster", "num_targets", "samples_per_pair"):
        out[name] = _check_count(name, sizes[name], 2)
    checkpoints = [_check_count("checkpoints entry", c) for c in sizes["checkpoints"]]
    if not checkpoints or sorted(set(checkpoints)) != checkpoints:
        raise ValueError(f"checkpoints must be increasing step counts >= 1; got {sizes['checkpoints']!r}")
    out["checkpoints"] = checkpoints
    for name in ("separation", "spread"):
        value = float(sizes[name])
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be finite and >= 0; got {sizes[name]!r}")
        out[name] = value
    low, high = DEFAULT_MEAN_RANGE
    if out["separation"] > (high - low) / 2:
        raise ValueError(
            f"separation must be <= {(high - low) / 2} so both centres lie in {DEFAULT_MEAN_RANGE}"
        )
    return out


def _one_suite(sizes: dict, seed: int, structureless: bool, progress: bool) -> dict:
    library, labels, targets, target_labels = two_centre_library(sizes, seed, structureless)
    trees = [library_tree(library, measure) for measure in MEASURES]
    post = NormalGamma(*(jnp.asarray(x).reshape(library.num_tasks, -1) for x in library.posterior))
    localizer = make_localizer(library)
    params = jax.tree.map(lambda *x: jnp.stack(x), *targets)
    base = jax.random.fold_in(jax.random.key(seed), _EXPLORE_TAG)
    keys = jax.vmap(lambda t: jax.random.split(jax.random.fold_in(base, t), sizes["num_seeds"]))(
        jnp.arange(sizes["num_targets"])
    )
    pairs, rewards = _explore(
        keys, library.world, params, localizer, jnp.asarray(library.q_values), sizes["checkpoints"][-1]
    )
    # Average distance to a cluster's members: column c of the weights averages cluster c.
    onehot = np.eye(2)[labels]
    scores = _target_scores(
        post,
        localizer.target_prior,
        jnp.asarray(onehot / onehot.sum(0)),
        pairs,
        rewards,
        jnp.asarray(sizes["checkpoints"]),
    )
    return {
        "distance": np.stack([t[0] for t in trees]),
        "found_label": np.stack([t[1] for t in trees]),
        "linkage": np.stack([t[2] for t in trees]),
        "ari_learned": np.array([adjusted_rand_index(labels, t[1]) for t in trees]),
        "assigned": np.asarray(jnp.argmin(scores, axis=-1)),
        "task_label": labels,
        "target_label": target_labels,
        "task_names": library.names,
    }


def run(profile: str = "quick", seed: int = 0, progress: bool = True, **overrides) -> xr.Dataset:
    """Run the similarity suite on the two-centre and the structureless suites.

    Parameters
    ----------
    profile : {"tiny", "quick", "paper"}
        Sizes from :data:`SIZES`.
    seed : int
        Draws the centres, the tasks, the targets, the libraries' samples and
        the exploration (each from ``fold_in(key(seed), tag)``); both suites
        use the same seed, so the structureless one differs only in its
        separation.
    progress : bool
        Show a progress bar over the two suites.
    **overrides
        Replace entries of ``SIZES[profile]``.

    Returns
    -------
    xarray.Dataset
        Over ``suite``, ``measure``, ``task``, ``target``, ``seed`` and ``checkpoint``.

    Raises
    ------
    ValueError
        For an unknown profile or override, or sizes out of range.
    """
    sizes = _check_sizes(resolve_sizes(SIZES, profile, overrides))
    _check_count("seed", seed, 0)
    parts = [
        _one_suite(sizes, seed, suite == "structureless", progress)
        for suite in tqdm(SUITES, desc="similarity suite: suites", disable=not progress)
    ]
    stack = lambda name: np.stack([p[name] for p in parts])
    target_labels = parts[0]["target_label"]
    assigned = stack("assigned")  # [suite, measure, target, seed, checkpoint]
    correct = assigned == target_labels[None, None, :, None, None]
    per_target = correct.mean(3)  # [suite, measure, target, checkpoint]
    num_targets = sizes["num_targets"]
    rate = per_target.mean(2)
    rate_se = per_target.std(2, ddof=1) / np.sqrt(num_targets)
    diff = per_target[:, 0] - per_target[:, 1]  # BTLT minus MSE, paired by target
    diff_mean, diff_se = diff.mean(1), diff.std(1, ddof=1) / np.sqrt(num_targets)
    checkpoints = np.array(sizes["checkpoints"])
    settle = checkpoints.tolist() + [checkpoints[-1] + 1]
    # The first checkpoint from which the argmax is right to the end (the last one when never).
    settle_step = np.array(settle)[np.asarray(kit.settle_step(correct)) - 1]
    n = 2 * sizes["num_per_cluster"]
    dims = ("suite", "measure")
    data_vars = {
        "distance": (dims + ("task", "task_b"), stack("distance")),
        "found_label": (dims + ("task",), stack("found_label")),
        "linkage": (dims + ("merge", "linkage_column"), stack("linkage")),
        "ari_learned": (dims, stack("ari_learned")),
        "task_label": (("task",), parts[0]["task_label"]),
        "target_label": (("target",), target_labels),
        "assigned": (dims + ("target", "seed", "checkpoint"), assigned),
        "recovery_rate": (dims + ("checkpoint",), rate),
        "recovery_se": (dims + ("checkpoint",), rate_se),
        "btlt_minus_mse": (("suite", "checkpoint"), diff_mean),
        "btlt_minus_mse_se": (("suite", "checkpoint"), diff_se),
        "settle_step": (dims + ("target", "seed"), settle_step),
    }
    coords = {
        "suite": list(SUITES),
        "measure": list(MEASURES),
        "task": list(parts[0]["task_names"]),
        "task_b": list(parts[0]["task_names"]),
        "merge": np.arange(n - 1),
        "linkage_column": ["left", "right", "height", "size"],
        "target": np.arange(num_targets),
        "seed": np.arange(sizes["num_seeds"]),
        "checkpoint": checkpoints,
        "claim": list(CLAIMS),
    }
    # Hoeffding: a mean of independent per-target rates with mean 1/2 exceeds
    # 1/2 + sqrt(log(1/FALSE_ALARM) / (2 N)) with probability <= FALSE_ALARM.
    chance_bound = 0.5 + math.sqrt(math.log(1 / FALSE_ALARM) / (2 * num_targets))
    two, null = SUITES.index("two_centre"), SUITES.index("structureless")
    mean_diff = diff[two].mean(1)  # over checkpoints, per target
    median_settle = np.median(settle_step[two], axis=(1, 2))
    data_vars["chance_bound"] = ((), chance_bound)
    data_vars["claim_holds"] = (
        ("claim",),
        np.array(
            [
                bool(mean_diff.mean() - MARGIN_SE * mean_diff.std(ddof=1) / np.sqrt(num_targets) > 0),
                bool(median_settle[0] < median_settle[1]),
            ]
        ),
    )
    last = -1
    checks = {
        "btlt_recovers_two_centres_between_learned_tasks": bool(
            stack("ari_learned")[two, 0] >= RECOVERED_ARI
        ),
        "btlt_assigns_partly_learned_targets_above_chance": bool(rate[two, 0, last] > chance_bound),
        "structureless_labels_not_recovered_between_learned_tasks": bool(
            stack("ari_learned")[null, 0] < RECOVERED_ARI
        ),
        "structureless_targets_assigned_at_chance": bool(rate[null, 0, last] <= chance_bound),
        "distances_are_finite": bool(np.isfinite(stack("distance")).all()),
    }
    settings = dict(
        profile=profile,
        seed=seed,
        linkage=LINKAGE,
        reward_key="pair",
        policy="random",
        target_prior="across_library_prior(tau='moment')",
        false_alarm=FALSE_ALARM,
        **sizes,
    )
    return make_result("similarity", data_vars, checks, settings, coords)


def draw_dendrogram(ax, tree, names, colours) -> None:
    """A scipy linkage ``tree`` as a dendrogram on ``ax``, leaf ``names[i]`` in ``colours[i]``."""
    dendrogram(
        tree, ax=ax, labels=list(names), leaf_rotation=90, color_threshold=0, above_threshold_color="0.3"
    )
    for tick in ax.get_xticklabels():
        tick.set_color(colours[list(names).index(tick.get_text())])


def plot_dendrogram(ax, result: xr.Dataset, suite: str, measure: str) -> None:
    """The saved linkage of ``suite`` under ``measure`` as a dendrogram, leaves coloured by their label."""
    colours = [("tab:blue", "tab:orange")[int(label)] for label in result.task_label.values]
    draw_dendrogram(
        ax,
        result.linkage.sel(suite=suite, measure=measure).values,
        [str(t) for t in result.task.values],
        colours,
    )
    ari = float(result.ari_learned.sel(suite=suite, measure=measure))
    unit = "nats per visit" if measure == "btlt" else "sum of squared mean differences"
    ax.set(title=f"{suite}, {measure}: ARI {ari:.2f}", ylabel=f"{LINKAGE} linkage ({unit})")


def plot(result: xr.Dataset) -> dict[str, Figure]:
    """Dendrograms of the learned libraries and the targets' recovery rate over steps, from a (saved) result."""
    tree_fig = Figure(figsize=(12, 8), layout="constrained")
    axes = tree_fig.subplots(len(SUITES), len(MEASURES))
    for i, suite in enumerate(SUITES):
        for j, measure in enumerate(MEASURES):
            plot_dendrogram(axes[i, j], result, suite, measure)
    tree_fig.suptitle("Learned libraries clustered by task distance (leaf colour: true centre)")

    rate_fig = Figure(figsize=(12, 4.5), layout="constrained")
    axes = rate_fig.subplots(1, len(SUITES))
    steps = result.checkpoint.values
    for ax, suite in zip(axes, SUITES):
        for measure in MEASURES:
            rate = result.recovery_rate.sel(suite=suite, measure=measure).values
            se = result.recovery_se.sel(suite=suite, measure=measure).values
            ax.plot(steps, rate, marker="o", label=measure)
            ax.fill_between(steps, rate - 2 * se, rate + 2 * se, alpha=0.2)
        ax.axhline(0.5, color="grey", lw=0.8, ls="--", label="chance")
        ax.axhline(float(result.chance_bound), color="grey", lw=0.8, ls=":", label="chance bound")
        ax.set(
            xscale="log",
            ylim=(-0.02, 1.02),
            xlabel="random-exploration steps",
            ylabel="targets assigned to their centre",
            title=f"{suite}: partly learned targets (±2 SE)",
        )
        ax.legend(fontsize="small")
    rate_fig.suptitle("Which library cluster is a partly learned target nearest to?")
    return {"dendrograms": tree_fig, "recovery": rate_fig}


def describe(result: xr.Dataset) -> str:
    """A short paragraph of what the numbers show."""
    s = result_settings(result)
    ari = result.ari_learned
    rate = result.recovery_rate.sel(suite="two_centre")
    first, last = result.checkpoint.values[[0, -1]]
    settle = result.settle_step.sel(suite="two_centre").median(("target", "seed"))
    diff = float(result.btlt_minus_mse.sel(suite="two_centre").mean())
    parts = [
        (
            f"{2 * s['num_per_cluster']} learned tasks around two centres {s['separation']:g} apart (spread "
            f"{s['spread']:g}), slip {s['slip']:g}: adjusted Rand index BTLT {float(ari.sel(suite='two_centre', measure='btlt')):.2f}, "
            f"MSE {float(ari.sel(suite='two_centre', measure='mse')):.2f}; on the structureless control "
            f"{float(ari.sel(suite='structureless', measure='btlt')):.2f} and "
            f"{float(ari.sel(suite='structureless', measure='mse')):.2f}."
        ),
        (
            f"Partly learned targets ({s['num_targets']} x {s['num_seeds']} seeds) assigned to their centre after "
            f"{first:,} / {last:,} random steps: BTLT {float(rate.sel(measure='btlt')[0]):.0%} / "
            f"{float(rate.sel(measure='btlt')[-1]):.0%}, MSE {float(rate.sel(measure='mse')[0]):.0%} / "
            f"{float(rate.sel(measure='mse')[-1]):.0%}; median settle step BTLT {float(settle.sel(measure='btlt')):,.0f}, "
            f"MSE {float(settle.sel(measure='mse')):,.0f} (a value above {last:,} means not settled)."
        ),
        "MSE "
        + (
            "recovers the structure less often than"
            if bool(result.claim_holds.sel(claim=CLAIMS[0]))
            else "is not significantly worse than"
        )
        + f" BTLT on partly learned targets (BTLT minus MSE {diff:+.2f} averaged over checkpoints).",
        (
            f"Structureless targets: BTLT assigns {float(result.recovery_rate.sel(suite='structureless', measure='btlt')[-1]):.0%} "
            "to their arbitrary label (chance 50 %)."
        ),
    ]
    return "<p>" + " ".join(parts) + "</p>"
