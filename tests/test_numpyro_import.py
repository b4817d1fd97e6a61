"""NumPyro works after ``import btlt_ppl`` whatever ArviZ imported first (btlt_ppl._numpyro_import)."""

import subprocess
import sys

import pytest

#: ``numpyro.factor`` reads ``numpyro.distributions.distribution.Unit``: the
#: attribute that ``import arviz`` then ``import numpyro.distributions``
#: leaves unbound; every NUTS run over a constrained site calls it.
FACTOR = "import numpyro; numpyro.factor('f', 0.0); print('factor ran')"


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def numpyro_is_left_unbound():
    """Whether this NumPyro and ArviZ show the bug without btlt_ppl (the negative control)."""
    control = _run("import arviz; import numpyro.distributions; " + FACTOR)
    assert control.returncode == 0 or "has no attribute 'distribution'" in control.stderr, control.stderr[-2000:]
    return control.returncode != 0


@pytest.mark.parametrize(
    "imports",
    ["import arviz; import numpyro.distributions; import btlt_ppl", "import arviz; import btlt_ppl"],
    ids=["numpyro-imported-before-btlt", "btlt-imports-numpyro"],
)
def test_numpyro_factor_runs_after_arviz_made_numpyro_lazy(numpyro_is_left_unbound, imports):
    if not numpyro_is_left_unbound:
        pytest.skip("this NumPyro and ArviZ no longer leave submodules unbound; _numpyro_import can go")
    result = _run(f"{imports}; {FACTOR}")
    assert result.returncode == 0 and "factor ran" in result.stdout, result.stderr[-2000:]
