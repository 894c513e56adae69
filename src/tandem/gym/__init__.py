"""gymnasium entry points of the tasks above the batched env: skills, the flat bin task and the
hierarchical bin task (ids in :mod:`tandem.registration`, registered on ``import tandem``)."""
