"""What every figure module shares: profiles, the command line, runs over targets, summaries, claims.

A figure module computes a labelled result (:func:`finish`, saved as
``<NAME>.nc``) and plots it from the saved file only. Its ``claims(ds)``
turns the saved numbers into rows of ``CLAIMS.md``; the same rows are the
result's named checks (a check passes when its claim reproduces fully).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
import xarray as xr
from matplotlib.figure import Figure
from tqdm.auto import tqdm

from btlt_ppl.learning.files import atomic_write
from btlt_ppl.learning.rollout import run_localization
from btlt_ppl.validation.kit import settle_step
from btlt_ppl.validation.results import make_result, save_result

__all__ = [
    "LIBRARY",
    "PROFILE_NAMES",
    "Claim",
    "cell_entries",
    "finish",
    "fmt",
    "localization_runs",
    "localization_summary",
    "main",
    "quartiles",
    "settle_step",
    "sizes",
    "spread",
    "verdict",
]

PROFILE_NAMES = ("tiny", "quick", "paper")
#: The thoroughly learned 14-task library of the quick and paper profiles, one place for every figure.
LIBRARY = dict(num_tasks=14, samples_per_pair=10_000, width=10, height=10)
QUANTILES = (0.25, 0.5, 0.75)
#: P(true task) at or above this counts as localized, and "localization
#: time" is the step from which it stays there (the paper gives no number).
LOCALIZED = 0.95


class Claim(NamedTuple):
    """One row of ``CLAIMS.md``: the paper's words, what we measured, whether it reproduces."""

    key: str
    paper: str
    measured: str
    verdict: str
    reason: str = ""


def verdict(full: bool, partial: bool = False) -> str:
    """``"yes"`` when the full criterion holds, ``"partly"`` for the weaker one, else ``"no"``."""
    return "yes" if full else "partly" if partial else "no"


def sizes(profiles: dict, profile: str, overrides: dict) -> dict:
    """The sizes of ``profile`` with ``overrides`` (``None`` values ignored) applied.

    Raises
    ------
    ValueError
        For an unknown profile or an override that names no size.
    """
    if profile not in profiles:
        raise ValueError(f"profile must be one of {tuple(profiles)}; got {profile!r}")
    given = {k: v for k, v in overrides.items() if v is not None}
    unknown = set(given) - set(profiles[profile])
    if unknown:
        raise ValueError(f"unknown sizes {sorted(unknown)}; allowed: {sorted(profiles[profile])}")
    return {**profiles[profile], **given}


def finish(name: str, data_vars: dict, coords: dict, settings: dict, claims_fn, out_dir) -> Path:
    """Label the result, derive its checks from ``claims_fn`` and save it as ``out_dir/<name>.nc``."""
    ds = xr.Dataset(data_vars, coords=coords, attrs={"settings": json.dumps(settings, sort_keys=True)})
    checks = {c.key: c.verdict == "yes" for c in claims_fn(ds)}
    result = make_result(f"paper_figures/{name}", dict(ds.data_vars), checks, settings, coords=ds.coords)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return save_result(result, out_dir / f"{name}.nc")


def save_figure(fig: Figure, out_dir, name: str) -> Path:
    """Write ``fig`` as ``out_dir/<name>.png`` (:func:`~btlt_ppl.learning.files.atomic_write`: the old PNG or the whole new one)."""
    return atomic_write(
        Path(out_dir) / f"{name}.png", lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    )


# --------------------------------------------------------------------------- measurements


def quartiles(x, axis=0):
    """Quartiles (0.25, 0.5, 0.75) of ``x`` along ``axis``, stacked first."""
    return np.quantile(np.asarray(x, float), QUANTILES, axis=axis)


def cell_entries(world, pairs, cell):
    """Whether each step entered ``cell = (x, y)``, from the recorded pairs ``[..., steps]``.

    A step entered the cell when the next step starts in it and this one did
    not (goals pay on entry only). The last step has no successor and counts
    as no entry.
    """
    x, y, _ = world.decode(np.asarray(pairs) // world.num_actions)
    inside = (np.asarray(x) == cell[0]) & (np.asarray(y) == cell[1])
    entered = ~inside[..., :-1] & inside[..., 1:]
    return np.concatenate([entered, np.zeros(entered.shape[:-1] + (1,), bool)], axis=-1)


def localization_runs(library, targets, num_seeds, num_steps, policy, key, progress=False, **settings):
    """:func:`~btlt_ppl.learning.rollout.run_localization` for each target, runs stacked as ``run = target x seed``.

    Target ``t`` uses ``jax.random.fold_in(key, t)``. ``targets`` are library
    indices or ``EnvParams``; ``run_target`` holds the index (``-1`` outside
    the library), ``run_seed`` the seed.
    """
    parts = []
    for i, target in enumerate(tqdm(targets, desc=policy, disable=not progress, leave=False)):
        ds = run_localization(
            library, None, target, num_steps, num_seeds, policy=policy, key=jax.random.fold_in(key, i), **settings
        )
        ds = ds.assign(run_target=("seed", np.full(num_seeds, ds.attrs["target_index"])))
        parts.append(ds.rename(seed="run").assign(run_seed=("run", np.arange(num_seeds))))
    out = xr.concat(parts, dim="run", combine_attrs="drop_conflicts")
    return out.assign_coords(run=np.arange(out.sizes["run"]))


def localization_summary(runs: xr.Dataset) -> dict:
    """P(true task) of every run of :func:`localization_runs`, summarised for saving.

    Returns ``p_true_quartiles`` (quantile, step), ``localization_step`` and
    ``max_jump`` (the largest one-step rise of P(true), from the uniform
    prior on) per run, and ``representative_probs`` (step, task): all tasks'
    P(T_i) in the *representative* run, the one with the (lower) median
    localization step, chosen by that rule rather than by eye.
    """
    probs = runs.btlt.values
    target = runs.run_target.values
    p_true = probs[np.arange(len(target)), :, target]
    loc = settle_step(p_true >= LOCALIZED)
    start = np.full((len(target), 1), 1 / probs.shape[-1])
    representative = int(np.argsort(loc, kind="stable")[(len(loc) - 1) // 2])
    return {
        "p_true_quartiles": (("quantile", "step"), quartiles(p_true)),
        "localization_step": (("run",), loc),
        "max_jump": (("run",), np.max(np.diff(p_true, axis=1, prepend=start), axis=1)),
        "run_target": (("run",), target),
        "representative_probs": (("step", "task"), probs[representative].astype(np.float32)),
        "representative_run": ((), representative),
    }


# --------------------------------------------------------------------------- wording


def fmt(x) -> str:
    """A number for the claims table: integers with separators, else 3 significant digits."""
    x = float(x)
    if x.is_integer():
        return f"{int(x):,}"
    return f"{x:.3g}"


def fmt_step(x, num_steps: int) -> str:
    """A step count, ``> num_steps`` for a censored one."""
    return f"> {num_steps:,}" if x > num_steps else fmt(np.round(x))


def spread(values, num_steps: int | None = None) -> str:
    """``median m (IQR a-b, n runs)`` of ``values``; step counts above ``num_steps`` read as censored."""
    q1, m, q3 = quartiles(values)
    show = (lambda v: fmt_step(v, num_steps)) if num_steps else fmt
    return f"median {show(m)} (IQR {show(q1)}–{show(q3)}, {np.size(values)} runs)"


# --------------------------------------------------------------------------- command line


def main(module, args=None) -> tuple[Path, Path]:
    """Parse ``args`` for ``module`` (a figure module), compute, plot, and print both paths."""
    parser = argparse.ArgumentParser(prog=f"python -m {module.__name__}", description=module.__doc__.splitlines()[0])
    parser.add_argument("--profile", default="quick", choices=PROFILE_NAMES)
    parser.add_argument("--steps", type=int, help="world steps per run (overrides the profile)")
    parser.add_argument("--seeds", type=int, help="seeds per target (overrides the profile)")
    parser.add_argument("--seed", type=int, default=0, help="master seed")
    parser.add_argument("--out", type=Path, default=Path("figures"), help="folder for the .nc and .png")
    ns = parser.parse_args(args)
    jax.config.update("jax_enable_x64", True)
    nc = module.compute(ns.profile, ns.seed, ns.out, progress=True, num_steps=ns.steps, num_seeds=ns.seeds)
    png = module.plot(nc, ns.out)
    print(nc)
    print(png)
    return nc, png
