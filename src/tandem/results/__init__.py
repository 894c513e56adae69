"""Reproducing Table 1: the table beside the paper's, bar charts, the static HTML report, `tandem reproduce`."""
