"""The shared argument checks: one real number by default, every entry of an array with ``elementwise``."""

import jax
import numpy as np
import pytest

from btlt_ppl.inference.checks import check_in_open_interval


def test_one_number_inside_passes_and_outside_names_the_interval():
    check_in_open_interval("h", 0.5, 0.0, 1.0)
    with pytest.raises(ValueError, match=r"h must lie in \(0.0, 1.0\); got"):
        check_in_open_interval("h", 1.0, 0.0, 1.0)


def test_a_setting_is_one_number_unless_elementwise():
    with pytest.raises(TypeError, match="h must be a real number"):
        check_in_open_interval("h", np.array([0.1, 0.2]), 0.0, 1.0)
    check_in_open_interval("h", np.array([0.1, 0.2]), 0.0, 1.0, elementwise=True)


def test_elementwise_names_the_first_entry_outside_and_its_index():
    with pytest.raises(ValueError, match=r"got 1.5 at index \(2,\)"):
        check_in_open_interval("h", np.array([0.1, 0.2, 1.5, np.nan]), 0.0, 1.0, elementwise=True)
    with pytest.raises(TypeError, match="dtype bool"):
        check_in_open_interval("h", np.array([True, False]), 0.0, 1.0, elementwise=True)


def test_tracers_pass_unchecked():
    jax.jit(lambda h: check_in_open_interval("h", h, 0.0, 1.0, elementwise=True) or h)(np.array([2.0]))
