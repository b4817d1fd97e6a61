"""NumPyro models of btlt_ppl (installed as ``btlt_ppl.models``)."""
