"""Validation suites of btlt_ppl (installed as ``btlt_ppl.validation``).

Each suite returns a labelled result (an ``xarray.Dataset`` or ``DataTree``)
that records its settings, seeds, figures of merit and named pass/fail checks.
"""
