"""Seeded reward datasets for the conjugacy suite.

The normal-gamma update is the exact posterior of the normal-gamma *model*
whatever data it is given; what non-normal data break is the model's fit, not
the algebra. The suite therefore runs on rewards that are normal, on the
two-point mixture that transition slip produces next to a wall (SPEC section
4), and on heavy-tailed rewards, and expects exact agreement on all three.
"""

from __future__ import annotations

import numpy as np

from btlt_ppl.inference.checks import check_count

__all__ = ["DATASETS", "heavy_tailed", "make_dataset", "normal", "slip_mixture"]


def normal(rng: np.random.Generator, num: int) -> np.ndarray:
    r"""Normal rewards, :math:`r_j \sim \mathcal N(1, 1)`: the model holds."""
    return rng.normal(1.0, 1.0, num)


def slip_mixture(rng: np.random.Generator, num: int, slip: float = 0.05) -> np.ndarray:
    r"""Slip-style rewards: 0 with probability :math:`1 - p`, :math:`-3` (a wall) with :math:`p`.

    .. math::

        r_j = -3\,B_j + \varepsilon_j, \qquad B_j \sim \mathrm{Bernoulli}(p),
        \quad \varepsilon_j \sim \mathcal N(0, 0.1^2),

    with :math:`p` = ``slip`` (default 0.05). The small noise keeps the
    variance positive when no wall is hit.
    """
    hits = rng.random(num) < slip
    return np.where(hits, -3.0, 0.0) + rng.normal(0.0, 0.1, num)


def heavy_tailed(rng: np.random.Generator, num: int) -> np.ndarray:
    r"""Heavy-tailed rewards, :math:`r_j \sim t_3`: finite variance, no fourth moment."""
    return rng.standard_t(3.0, num)


#: Name -> generator ``(rng, num) -> rewards``.
DATASETS = {"normal": normal, "slip_mixture": slip_mixture, "heavy_tailed": heavy_tailed}


def make_dataset(name: str, seed: int = 0, num: int = 50) -> np.ndarray:
    """Rewards of dataset ``name`` (a key of :data:`DATASETS`), ``num`` of them, from ``seed``.

    Raises
    ------
    ValueError
        When ``name`` is unknown or ``num`` is not a positive integer.
    """
    if name not in DATASETS:
        raise ValueError(f"name must be one of {sorted(DATASETS)}; got {name!r}")
    num = check_count("num", num)
    return DATASETS[name](np.random.default_rng(seed), num)
