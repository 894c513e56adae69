"""Evaluation of methods on the bin task, and the Table 1 reproduction."""
