"""The paper's experiments as benchmarks: ``bp bench static`` (its figure 5) and ``bp bench shifting`` (figure 6).

* :mod:`.spec`: what a bench runs: :class:`~.spec.BenchSpec` -> :class:`~.spec.Trial` list
  (one learning run of one learner, cup and initialisation seed each).
* :mod:`.execute`: runs the trials on dask.distributed (a ``LocalCluster`` by
  default, or an existing scheduler) and writes every trial's rollouts into
  one store, from the driver only; ``resume`` skips the trials already stored.
* :mod:`.results`: the summary (first successes, success-rate and reward
  curves, shifting statistics), computed from the store alone.
* :mod:`.figures`, :mod:`.report`: PNG figures and ``report.md``.

The unit of work is a trial: results do not depend on the number of
workers or on the cluster (each trial is deterministic given its learner,
cup and seed), which a test checks bit for bit.

Importing this package is cheap: ``bp --help`` imports its command module.
"""
