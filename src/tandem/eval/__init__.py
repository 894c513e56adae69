"""Evaluation of methods on the bin task: the method registry and ``tandem eval``. Table 1's
reproduction is :mod:`tandem.results.reproduce`."""
