"""One module per figure of the paper (installed as ``btlt_ppl.paper_figures``)."""
