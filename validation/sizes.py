"""Profile sizes shared by the validation suites: one resolver, one integer check."""

from __future__ import annotations

from btlt_ppl.inference.checks import check_count

__all__ = ["PROFILES", "check_count", "resolve_sizes"]

#: The size profiles every suite defines, smallest first.
PROFILES = ("tiny", "quick", "paper")


def resolve_sizes(table: dict, profile: str, overrides: dict) -> dict:
    """The sizes of ``profile`` in a suite's ``SIZES`` ``table``, with ``overrides`` replacing entries.

    Raises
    ------
    ValueError
        For a profile not in ``table`` or an override that names no size.
    """
    if profile not in table:
        raise ValueError(f"profile must be one of {tuple(table)}; got {profile!r}")
    unknown = set(overrides) - set(table[profile])
    if unknown:
        raise ValueError(f"unknown size overrides {sorted(unknown)}; allowed: {sorted(table[profile])}")
    return {**table[profile], **overrides}
