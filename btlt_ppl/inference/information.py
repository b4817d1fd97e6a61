r"""Expected information gain: the mutual information between the task and the next reward (SPEC section 7).

The localizer's posterior :math:`\pi_i = P(T_i \mid \mathrm{data})` says how
unsure the agent is about the task. Taking an action whose reward lands on key
:math:`\kappa` (:mod:`btlt_ppl.envs.keys`) yields a reward :math:`R`. Under the
generative task-identity model (SPEC section 6), given task :math:`i` the
reward of key :math:`\kappa` follows task :math:`i`'s posterior predictive of
one new reward (SPEC section 2),

.. math::

    f_i(r) = t_{2\alpha_i}\!\left(r;\ \theta_i,\ \sqrt{\beta_i(\tau_i + 1)/(\alpha_i\tau_i)}\right),

so :math:`R` is the mixture :math:`\bar f = \sum_i \pi_i f_i` and its expected
information about :math:`T` is

.. math::

    I(T; R) = H(\bar f) - \sum_i \pi_i H(f_i) = \sum_i \pi_i\, \mathrm{KL}(f_i \,\|\, \bar f)
    \in [0,\ H(\pi)].

The predictive is the library's (the target's own earlier rewards at the key
are not added to it): exact for an unvisited key, and for a key the library
learned from :math:`N` rewards its shift from the target's :math:`n` rewards is of
order :math:`n/N` (:math:`N = 10^4` in the suites).

**No closed form, and what replaces it.** The entropy of a mixture of Student-t
(or normal) laws has no closed form. Two cases do: tasks that agree on a key
give :math:`I = 0`, and laws that never overlap give :math:`I = H(\pi)`. The
form below is exact in both whatever the quadrature, and smooth in between.
Order the tasks by decreasing spread (:math:`1 \dots n`) and let
:math:`F_m = \sum_{l < m} \pi_l f_l` be the mixture of the broader ones.
Telescoping :math:`\int \bar f \log \bar f = \sum_m \int (F_m + \pi_m f_m)\log(F_m + \pi_m f_m) - F_m \log F_m`
gives

.. math::

    I(T; R) = H(\pi) - \sum_m \pi_m\, E_{f_m}\!\left[\varphi(u_m(R))\right],
    \qquad u_m = \log\frac{F_m}{\pi_m f_m}, \qquad
    \varphi(u) = \log(1 + e^u) + e^u \log(1 + e^{-u}),

with :math:`H(\pi) = -\sum_m \pi_m \log\pi_m`. The differential entropies
cancel. :math:`\varphi` is smooth, :math:`\varphi(-\infty) = 0` and
:math:`\varphi(u) \approx u + 1` for large :math:`u`. Where task :math:`m`'s law
equals the broader ones, :math:`u_m` is a constant and the sum gives exactly
:math:`H(\pi)`, so :math:`I = 0` to rounding. A task far from every broader
one has :math:`u_m \to -\infty` and adds its full :math:`-\pi_m\log\pi_m`. The
telescoping holds in any order. Taking the broader tasks first keeps
:math:`F_m` smooth on task :math:`m`'s scale, so a narrow law (a deterministic
reward's predictive, sd about :math:`10^{-3}`) is integrated at its own scale
and never missed by the nodes of a broad one.

**Quadrature.** :math:`E_{f_m}` is a product rule over the scale mixture
:math:`t_{2\alpha} = \int \mathcal N(0, 1/w)\,\mathrm{Gamma}(w; \alpha, \alpha)\,dw`:
Gauss-Hermite in the normal (``num_hermite`` nodes) and Gauss-Hermite on normal
scores in the mixing variable, :math:`w_j = G_\alpha^{-1}(\Phi(v_j))/\alpha`
(``num_mixing`` nodes; its integrand grows like :math:`v^2/\alpha` in the tails,
a polynomial, where a Gauss-Laguerre rule meets a log singularity). The weights
sum to 1 exactly, which the two exact cases above need. Elsewhere the error
of the rule is measured against adaptive quadrature in the tests and reported
in the README.

**Transitions.** Under transition keys the agent observes the next state
:math:`S'` with the reward. In an MGMDP :math:`S'` is independent of the task,
so by the chain rule :math:`I(T; S', R) = \sum_{s'} P(s' \mid s, a)\, I(T; R \mid s')`
(:func:`transition_information_gain`).

Everything is vectorised over leading key axes: a :class:`GainTable` is
precomputed once per library, then :func:`information_gain` costs
:math:`O(n^2 Q)` multiply-adds per key and posterior (a matrix product) and
is jittable.

**Keys that cannot inform.** A gain table of every key of a library costs
:math:`n^2 Q` numbers per key. :func:`key_gains` keeps only the keys whose
weight :math:`w_\kappa` (the probability with which an action reaches the
key) times the posterior-free bound :math:`\max_{i,l}\mathrm{KL}(f_i\|f_l)`
(:func:`kl_divergence`) exceeds a tolerance :math:`\varepsilon`; the others
get gain 0. Since :math:`I(T; R \mid \kappa) \le \max_{i,l}\mathrm{KL}`, for
every posterior the gain of an action that reaches :math:`K` keys is then low
by at most :math:`K \varepsilon`.

References
----------
T. M. Cover and J. A. Thomas, *Elements of Information Theory*, 2nd ed.,
Wiley, 2006, sections 2.4 and 8.6.
G. H. Golub and J. H. Welsch, "Calculation of Gauss quadrature rules",
*Mathematics of Computation* 23, 221-230, 1969.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import gammaincinv, ndtr

from btlt_ppl.inference.checks import check_count, check_positive, concrete
from btlt_ppl.inference.normal_gamma import NormalGamma, log_gamma_half_ratio

__all__ = [
    "GainTable",
    "KeyGains",
    "RewardLaws",
    "all_key_gains",
    "gain_table",
    "gains_at",
    "information_gain",
    "key_divergences",
    "key_gains",
    "kl_divergence",
    "mutual_information",
    "predictive_laws",
    "quadrature_rule",
    "transition_information_gain",
]


class RewardLaws(NamedTuple):
    r"""Student-t laws of one reward per task, the task axis **last**: fields ``[..., n_tasks]``.

    Parameters
    ----------
    loc : array
        :math:`\theta_i`.
    scale : array
        The t scale, > 0.
    alpha : array
        Half the degrees of freedom, :math:`\nu_i = 2\alpha_i`; :math:`\alpha_i > 1`
        (a finite variance).
    """

    loc: jnp.ndarray
    scale: jnp.ndarray
    alpha: jnp.ndarray


class GainTable(NamedTuple):
    r"""Everything :func:`information_gain` needs that does not depend on the posterior.

    For key batch ``[...]``, tasks ``m`` (the outer expectation) and ``l``,
    and ``Q`` quadrature nodes :math:`r_{mq}` of task :math:`m`'s law:

    Parameters
    ----------
    density : array ``[..., n, Q, n]``
        :math:`f_l(r_{mq}) / e^{c_{mq}}` where task :math:`l` is broader than
        :math:`m`, else 0, so that :math:`F_m(r_{mq}) = e^{c_{mq}} \sum_l \pi_l\, \mathrm{density}_{mql}`.
    log_offset : array ``[..., n, Q]``
        :math:`c_{mq}`, the largest :math:`\log f_l(r_{mq})` over the broader
        tasks (0 where there are none).
    log_own : array ``[..., n, Q]``
        :math:`\log f_m(r_{mq})`.
    weight : array ``[..., n, Q]``
        Quadrature weights, summing to 1 over ``Q``.
    """

    density: jnp.ndarray
    log_offset: jnp.ndarray
    log_own: jnp.ndarray
    weight: jnp.ndarray


def _check_laws(laws: RewardLaws) -> None:
    if not isinstance(laws, RewardLaws):
        raise TypeError(f"laws must be RewardLaws (loc, scale, alpha); got {type(laws).__name__}")
    shapes = [np.shape(x) for x in laws]
    if len(set(shapes)) != 1 or len(shapes[0]) == 0 or shapes[0][-1] == 0:
        raise ValueError(
            f"laws fields must share one shape [..., n_tasks] with n_tasks >= 1; got {shapes}"
        )
    scale, alpha = concrete(laws.scale), concrete(laws.alpha)
    if scale is not None and not np.all(np.isfinite(scale) & (scale > 0)):
        raise ValueError("laws.scale must be finite and > 0")
    if alpha is not None and not np.all(np.isfinite(alpha) & (alpha > 1)):
        raise ValueError("laws.alpha must be finite and > 1 (a law with finite variance)")


def predictive_laws(library: NormalGamma) -> RewardLaws:
    r"""Each task's posterior predictive of one new reward per key, the task axis moved last.

    .. math::

        f_i = t_{2\alpha_i}\!\left(\theta_i,\ \sqrt{\beta_i(\tau_i + 1)/(\alpha_i\tau_i)}\right)

    (SPEC section 2), from a library of shape ``[n_tasks, *key_shape]``; the
    result has fields ``[*key_shape, n_tasks]``.

    Raises
    ------
    ValueError
        On invalid parameters or :math:`\alpha \le 1`.
    """
    library.validate()
    shape = np.broadcast_shapes(*(np.shape(x) for x in library))
    if len(shape) == 0:
        raise ValueError("library must have a leading task axis")
    theta, tau, alpha, beta = (jnp.moveaxis(jnp.broadcast_to(x, shape), 0, -1) for x in library)
    laws = RewardLaws(theta, jnp.sqrt(beta * (tau + 1) / (alpha * tau)), alpha)
    _check_laws(laws)
    return laws


def _t_log_density(r, laws: RewardLaws):
    r""":math:`\log t_{2\alpha}(r; \theta, s)`, with the normaliser from :func:`~btlt_ppl.inference.normal_gamma.log_gamma_half_ratio`."""
    loc, scale, alpha = laws
    z = (r - loc) / scale
    return (
        log_gamma_half_ratio(alpha)
        - 0.5 * jnp.log(2 * jnp.pi * alpha)
        - jnp.log(scale)
        - (alpha + 0.5) * jnp.log1p(z * z / (2 * alpha))
    )


def quadrature_rule(laws: RewardLaws, num_hermite: int = 16, num_mixing: int = 3):
    r"""Nodes and weights of :math:`E_{f_m}[g(R)]` for every law: two ``[..., n, Q]`` arrays, ``Q = num_hermite * num_mixing``.

    .. math::

        E_{f_m}[g(R)] \approx \sum_{i,j} h_i\, \eta_j\;
        g\!\left(\theta_m + s_m\, x_i / \sqrt{w_{mj}}\right), \qquad
        w_{mj} = \frac{G_{\alpha_m}^{-1}(\Phi(v_j))}{\alpha_m},

    with :math:`(x_i, h_i)` and :math:`(v_j, \eta_j)` Gauss-Hermite rules of
    the standard normal (weights normalised to 1) and :math:`G_\alpha^{-1}` the
    inverse regularised lower incomplete gamma function, so that
    :math:`w \sim \mathrm{Gamma}(\alpha, \text{rate } \alpha)` and
    :math:`x/\sqrt w \sim t_{2\alpha}`. Exact for polynomials in :math:`x` of
    degree :math:`< 2\,` ``num_hermite`` at each :math:`w`.
    """
    _check_laws(laws)
    num_hermite = check_count("num_hermite", num_hermite)
    return _quadrature_rule(laws, _mixing_nodes(laws, check_count("num_mixing", num_mixing)), num_hermite)


@partial(jax.jit, static_argnames="num_mixing")
def _mixing_nodes_flat(alpha, num_mixing: int):
    v, _ = np.polynomial.hermite_e.hermegauss(num_mixing)
    # One node at the median when num_mixing is 1: Phi(0) = 1/2.
    return gammaincinv(alpha[:, None], ndtr(jnp.asarray(v, alpha.dtype))) / alpha[:, None]


def _mixing_nodes(laws: RewardLaws, num_mixing: int):
    """:math:`w_{mj}`, ``[..., n, num_mixing]``; the laws padded to a power-of-two count, so few sizes compile."""
    alpha = jnp.asarray(laws.alpha, jnp.result_type(float, *laws))
    flat = alpha.ravel()
    bucket = max(8, 1 << (flat.size - 1).bit_length())
    padded = jnp.concatenate([flat, jnp.full(bucket - flat.size, 2.0, flat.dtype)])
    return _mixing_nodes_flat(padded, num_mixing)[: flat.size].reshape(alpha.shape + (num_mixing,))


@partial(jax.jit, static_argnames="num_hermite")
def _quadrature_rule(laws: RewardLaws, w, num_hermite: int):
    dtype = jnp.result_type(float, *laws)
    num_mixing = w.shape[-1]
    x, hx = np.polynomial.hermite_e.hermegauss(num_hermite)
    _, hv = np.polynomial.hermite_e.hermegauss(num_mixing)
    offsets = jnp.asarray(x, dtype)[:, None] / jnp.sqrt(w)[..., None, :]
    nodes = jnp.asarray(laws.loc, dtype)[..., None, None] + jnp.asarray(laws.scale, dtype)[..., None, None] * offsets
    weights = jnp.asarray(np.outer(hx / hx.sum(), hv / hv.sum()), dtype)
    shape = nodes.shape[:-2] + (num_hermite * num_mixing,)
    return nodes.reshape(shape), jnp.broadcast_to(weights.reshape(-1), shape)


def _spread_rank(laws: RewardLaws):
    """Rank of each task by decreasing standard deviation, ties by index (0 = broadest)."""
    sd = laws.scale * jnp.sqrt(laws.alpha / (laws.alpha - 1))
    order = jnp.argsort(-sd, axis=-1, stable=True)
    return jnp.argsort(order, axis=-1)


def _log_density_table(laws: RewardLaws, nodes):
    r"""``[..., m, Q, l]``: :math:`\log f_l` at the nodes of task :math:`m`."""
    expand = RewardLaws(*(jnp.asarray(x)[..., None, None, :] for x in laws))
    return _t_log_density(nodes[..., None], expand)


def gain_table(laws: RewardLaws, num_hermite: int = 16, num_mixing: int = 3) -> GainTable:
    r"""Precompute the posterior-free part of :func:`information_gain` for every key of ``laws``.

    Memory is :math:`n^2 Q` numbers per key; build it for the keys that matter.

    Raises
    ------
    ValueError, TypeError
        On invalid laws or node counts.
    """
    _check_laws(laws)
    num_hermite = check_count("num_hermite", num_hermite)
    return _gain_table(laws, _mixing_nodes(laws, check_count("num_mixing", num_mixing)), num_hermite)


@partial(jax.jit, static_argnames="num_hermite")
def _gain_table(laws: RewardLaws, w, num_hermite: int) -> GainTable:
    nodes, weight = _quadrature_rule(laws, w, num_hermite)
    log_f = _log_density_table(laws, nodes)
    n = log_f.shape[-1]
    log_own = jnp.take_along_axis(log_f, jnp.broadcast_to(jnp.arange(n)[:, None, None], log_f.shape[:-1] + (1,)), -1)[..., 0]
    rank = _spread_rank(laws)
    broader = (rank[..., None, :] < rank[..., :, None])[..., :, None, :]  # [..., m, 1, l]
    masked = jnp.where(broader, log_f, -jnp.inf)
    peak = jnp.max(masked, axis=-1)
    log_offset = jnp.where(jnp.isfinite(peak), peak, 0.0)
    density = jnp.where(broader, jnp.exp(masked - log_offset[..., None]), 0.0)
    return GainTable(density, log_offset, log_own, weight)


def _phi(u):
    r""":math:`\varphi(u) = \log(1 + e^u) + e^u\log(1 + e^{-u})`, evaluated without overflow.

    For :math:`u > 0` the second term is :math:`\log(1 + x)/x` with
    :math:`x = e^{-u} \in (0, 1)`. :math:`u` is clipped where :math:`e^{\pm u}`
    would leave the floating-point range; beyond that :math:`\varphi` is 0 or
    :math:`u + 1` to rounding. Both branches need only :math:`e^{-|u|}` and its
    ``log1p``: one exponential and one logarithm per node, where a branch of
    its own each took two (the values are the same bit for bit, since
    :math:`-|u|` is :math:`u` or :math:`-u` exactly).
    """
    bound = -float(np.log(np.finfo(u.dtype).tiny)) - 8.0
    u = jnp.clip(u, -bound, bound)
    e = jnp.exp(-jnp.abs(u))  # e^u for u <= 0, e^{-u} for u > 0
    log1p_e = jnp.log1p(e)
    negative = log1p_e + e * (log1p_e - u)
    positive = u + log1p_e + log1p_e / e
    return jnp.where(u <= 0, negative, positive)


def information_gain(table: GainTable, probs):
    r""":math:`I(T; R)` of every key of ``table`` under the task posterior ``probs`` (module docstring).

    .. math::

        I(T; R) = H(\pi) - \sum_m \pi_m \sum_q \omega_{mq}\, \varphi\!\left(\log F_m(r_{mq}) - \log\pi_m - \log f_m(r_{mq})\right),

    clipped to :math:`[0, H(\pi)]`, the range of a mutual information, against
    the quadrature's rounding. Tasks of probability 0 add nothing. Pure and
    jittable.

    Parameters
    ----------
    table : GainTable
        From :func:`gain_table`, batch ``[...]``.
    probs : array ``[n_tasks]`` or ``[..., n_tasks]``
        :math:`\pi`, non-negative and summing to 1 (not checked under ``jit``).

    Returns
    -------
    array ``[...]``
        Nats per reward.
    """
    probs = jnp.asarray(probs, table.density.dtype)
    value = concrete(probs)
    if value is not None and (
        value.shape[-1:] != table.density.shape[-1:]
        or not np.all(value >= 0)
        or not np.allclose(value.sum(-1), 1.0, atol=1e-6)
    ):
        raise ValueError(
            f"probs must be {table.density.shape[-1]} non-negative task probabilities summing to 1; got {value!r}"
        )
    return _information_gain(table, probs)


@jax.jit
def _information_gain(table: GainTable, probs):
    mixture = jnp.einsum("...mql,...l->...mq", table.density, probs)
    log_p = jnp.log(jnp.where(probs > 0, probs, 1.0))
    log_f = table.log_offset + jnp.log(mixture)
    u = log_f - log_p[..., :, None] - table.log_own
    expected = jnp.sum(table.weight * _phi(u), axis=-1)
    entropy = -jnp.sum(probs * log_p, axis=-1)
    gain = entropy - jnp.sum(jnp.where(probs > 0, probs * expected, 0.0), axis=-1)
    return jnp.clip(gain, 0.0, entropy)


def mutual_information(laws: RewardLaws, probs, num_hermite: int = 16, num_mixing: int = 3):
    r""":math:`I(T; R)` for reward laws ``[..., n_tasks]`` and posterior ``probs``: :func:`information_gain` of :func:`gain_table`."""
    return information_gain(gain_table(laws, num_hermite, num_mixing), probs)


def kl_divergence(laws: RewardLaws, num_hermite: int = 16, num_mixing: int = 3):
    r""":math:`\mathrm{KL}(f_i \,\|\, f_l) = E_{f_i}[\log f_i(R) - \log f_l(R)]` for every pair of tasks, ``[..., n, n]``.

    By the rule of :func:`quadrature_rule` under :math:`f_i`; 0 on the
    diagonal. It bounds the gain of a key for **every** posterior: by
    convexity of the divergence in its second argument,

    .. math::

        I(T; R) = \sum_i \pi_i\, \mathrm{KL}\Bigl(f_i \,\Big\|\, \sum_l \pi_l f_l\Bigr)
        \le \sum_{i,l} \pi_i \pi_l\, \mathrm{KL}(f_i \,\|\, f_l)
        \le \max_{i,l} \mathrm{KL}(f_i \,\|\, f_l).

    Accurate where the laws are alike (a smooth log-ratio); where they are far
    apart the value is large and its relative error is that of the rule.
    """
    _check_laws(laws)
    num_hermite = check_count("num_hermite", num_hermite)
    return _kl_divergence(laws, _mixing_nodes(laws, check_count("num_mixing", num_mixing)), num_hermite)


@partial(jax.jit, static_argnames="num_hermite")
def _kl_divergence(laws: RewardLaws, w, num_hermite: int):
    nodes, weight = _quadrature_rule(laws, w, num_hermite)
    log_f = _log_density_table(laws, nodes)
    n = log_f.shape[-1]
    own = jnp.take_along_axis(log_f, jnp.broadcast_to(jnp.arange(n)[:, None, None], log_f.shape[:-1] + (1,)), -1)
    kl = jnp.sum(weight[..., None] * (own - log_f), axis=-2)
    return jnp.where(jnp.eye(n, dtype=bool), 0.0, kl)


def transition_information_gain(key_gain, outcome_prob):
    r"""Gain of an action under transition keys: :math:`\sum_k P(k \mid s, a)\, I(T; R \mid k)`, summed over the last axis.

    The agent sees the next state with the reward. In an MGMDP
    :math:`P(s' \mid s, a)` is the same for every task, so :math:`I(T; S') = 0`
    and the chain rule gives

    .. math::

        I(T; S', R) = I(T; S') + I(T; R \mid S') = \sum_{s'} P(s' \mid s, a)\, I(T; R \mid s'),

    one term per canonical outcome :math:`k^*` (:mod:`btlt_ppl.envs.keys`) with its
    probability (the summed probability of the outcomes that share its next
    state).

    Parameters
    ----------
    key_gain : array ``[..., K]``
        :math:`I(T; R \mid k)` per outcome slot.
    outcome_prob : array ``[..., K]``
        :math:`P(k \mid s, a)`, 0 for slots that are no canonical outcome.
    """
    return jnp.sum(jnp.asarray(outcome_prob) * jnp.asarray(key_gain), axis=-1)



class KeyGains(NamedTuple):
    r"""A :class:`GainTable` of the informative keys of a flat key axis ``[P]`` (:func:`key_gains`).

    Parameters
    ----------
    table : GainTable
        Batch ``[J]``, one row per kept key.
    kept : int array ``[J]``
        The flat keys kept, increasing.
    slot : int array ``[P]``
        Row of each key in ``table``, ``J`` for a key left out (gain 0).
    """

    table: GainTable
    kept: jnp.ndarray
    slot: jnp.ndarray


def key_divergences(laws: RewardLaws, num_hermite: int = 16, num_mixing: int = 3, batch_size: int = 256):
    r""":func:`kl_divergence` of flat laws ``[P, n_tasks]``, ``batch_size`` keys at a time: ``[P, n, n]``.

    Memory is :math:`n^2 Q` numbers per key of a batch, not of the library.

    Raises
    ------
    ValueError
        On laws that are not ``[P, n_tasks]``, invalid laws or counts.
    """
    _check_laws(laws)
    if np.ndim(laws.loc) != 2:
        raise ValueError(f"laws must be flat, [P, n_tasks]; got shape {np.shape(laws.loc)}")
    w = _mixing_nodes(laws, check_count("num_mixing", num_mixing))
    return _key_divergences(laws, w, check_count("num_hermite", num_hermite), check_count("batch_size", batch_size))


@partial(jax.jit, static_argnames=("num_hermite", "batch_size"))
def _key_divergences(laws: RewardLaws, w, num_hermite: int, batch_size: int):
    return jax.lax.map(
        lambda one: _kl_divergence(RewardLaws(*(x[None] for x in one[0])), one[1][None], num_hermite)[0],
        (laws, w),
        batch_size=batch_size,
    )


def key_gains(
    laws: RewardLaws,
    weight,
    tolerance: float = 1e-4,
    num_hermite: int = 16,
    num_mixing: int = 3,
    batch_size: int = 256,
    divergence=None,
) -> KeyGains:
    r"""The gain table of the keys that can inform, :math:`w_\kappa \max_{i,l}\mathrm{KL}(f_{i\kappa}\|f_{l\kappa}) > \varepsilon`.

    Eager (the number of kept keys decides shapes); the result is a pytree
    for :func:`gains_at` and :func:`all_key_gains` under ``jit``. Every key
    left out has :math:`w_\kappa I(T; R \mid \kappa) \le \varepsilon` for
    every posterior (module docstring).

    Parameters
    ----------
    laws : RewardLaws
        Flat ``[P, n_tasks]`` (:func:`predictive_laws` of a library, reshaped).
    weight : array ``[P]``
        :math:`w_\kappa \in [0, 1]`: 1 for pair keys, the outcome probability
        for transition keys.
    tolerance : float
        :math:`\varepsilon > 0`, nats.
    num_hermite, num_mixing, batch_size : int
        Quadrature nodes (:func:`quadrature_rule`) and keys per batch.
    divergence : array ``[P, n, n]``, optional
        :func:`key_divergences` of ``laws`` when already computed.

    Raises
    ------
    ValueError
        On invalid laws, a ``weight`` that is not ``[P]`` in [0, 1], a
        ``tolerance`` that is not > 0, or invalid counts.
    """
    check_positive("tolerance", tolerance)
    if divergence is None:
        divergence = key_divergences(laws, num_hermite, num_mixing, batch_size)
    weight = np.asarray(weight)
    if weight.shape != np.shape(laws.loc)[:1] or not np.all((weight >= 0) & (weight <= 1)):
        raise ValueError(f"weight must be [P] = {np.shape(laws.loc)[:1]} values in [0, 1]; got shape {weight.shape}")
    bound = weight * np.asarray(jnp.max(divergence, axis=(-2, -1)))
    kept = np.flatnonzero(bound > tolerance)
    slot = np.full(weight.shape, kept.size, np.int32)
    slot[kept] = np.arange(kept.size)
    table = gain_table(RewardLaws(*(jnp.asarray(x)[kept] for x in laws)), num_hermite, num_mixing)
    return KeyGains(table, jnp.asarray(kept, jnp.int32), jnp.asarray(slot))


def gains_at(gains: KeyGains, probs, keys):
    r""":math:`I(T; R \mid \kappa)` at flat ``keys`` (any shape) under ``probs``, 0 at keys left out; jittable."""
    num_kept = gains.kept.shape[0]
    if num_kept == 0:
        return jnp.zeros(jnp.shape(keys), gains.table.weight.dtype)
    row = jnp.minimum(gains.slot[keys], num_kept - 1)
    value = information_gain(GainTable(*(x[row] for x in gains.table)), probs)
    return jnp.where(gains.slot[keys] < num_kept, value, 0.0)


def all_key_gains(gains: KeyGains, probs):
    r""":math:`I(T; R \mid \kappa)` of every flat key ``[P]`` under ``probs``, 0 at keys left out; jittable."""
    value = information_gain(gains.table, probs)
    return jnp.zeros(gains.slot.shape, value.dtype).at[gains.kept].set(value)
