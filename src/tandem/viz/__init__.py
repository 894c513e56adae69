"""Charts: training curves, the scene's top view, per-arm schedule (Gantt) charts. The results
report and its bar charts are in :mod:`tandem.results`."""
