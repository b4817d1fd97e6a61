"""Calibration assertions for users' own test suites, and a pytest plugin.

>>> from btlt_ppl.testing import assert_matches_mcmc, assert_sbc_uniform, assert_coverage

Each assertion is a test with a declared false-alarm rate (see
:mod:`btlt_ppl.testing.assertions`); :mod:`btlt_ppl.testing.plugin` gives
reproducible per-test keys (``btlt_key``) and a ``--btlt-full`` switch for
large sizes; :func:`btlt_ppl.testing.ess.ess_mean` is ArviZ's ESS of the
mean for many quantities at once.
"""

from btlt_ppl.testing import assertions

# The public API is exactly assertions.__all__.
from btlt_ppl.testing.assertions import *  # noqa: F403

__all__ = assertions.__all__
