"""Benchmarks of learners: ``bp bench run`` over any registered learners, scenario and simulator, and its presets,
the paper's experiments, ``bp bench static`` (its figure 5) and ``bp bench shifting`` (figure 6).

* :mod:`.spec`: what a bench runs: :class:`~.spec.BenchSpec` -> :class:`~.spec.Trial` list
  (one learning run, a :class:`~beerpong_core.spec.RunSpec`, of one learner, cup and initialisation seed each);
  the presets :func:`~.spec.paper_static`, :func:`~.spec.paper_shifting` and :func:`~.spec.quick_spec`.
* :mod:`.execute`: runs the trials on dask.distributed (a ``LocalCluster`` by
  default, or an existing scheduler) and writes every trial's rollouts into
  one store, from the driver only; ``resume`` skips the trials already stored.
* :mod:`.results`: the summary (first successes of the rollouts and of the
  learner's policy, success-rate and reward curves, and, when the stored cups
  move, the first throws after a move), computed from the store alone.
* :mod:`.figures`, :mod:`.report`: PNG figures and ``report.md``, chosen by what the summary holds.

The unit of work is a trial: results do not depend on the number of
workers or on the cluster (each trial is deterministic given its run spec),
which a test checks bit for bit.

Importing this package is cheap: ``bp --help`` imports its command module.
"""
