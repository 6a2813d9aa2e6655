"""The plugin hooks: the manual for plugin authors.

beerpong finds plugins through the ``beerpong`` entry-point group.  A plugin
is a module (named by its entry point) holding functions decorated with
:data:`hookimpl`, each named after one hook below.  The built-in simulator,
learners, scenarios and loggers are registered in exactly this way, so they
are the worked examples.  A minimal third-party plugin::

    # my_plugin.py
    from beerpong_core.hookspecs import hookimpl

    class MyLearner:
        name = "mine"
        hyperparameters = {"step": float}
        ...

    @hookimpl
    def bp_register_learners(register):
        register("mine", MyLearner, description="my learner")

    # pyproject.toml
    [project.entry-points.beerpong]
    mine = "my_plugin"

Every hook only *registers* things: it is called once when the plugin
manager loads, gets a ``register`` callable (or the CLI group) and must not do
expensive work (do not import Drake or build diagrams there; register a
factory that does it on first use).  ``bp --help`` calls these hooks, and
must stay fast.

A plugin implementing a hook whose name is not one of these (what pluggy's
``check_pending`` finds), or whose import fails, is skipped as broken when the
plugins load: a warning names it, the misspelt hook and the fix, ``bp
plugins`` lists it as broken and ``bp plugins --check`` fails; everything
else keeps working, so a misspelt hook never silently does nothing.  Two
plugins registering the same name under one hook is an error naming both.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pluggy

__all__ = ["hookspec", "hookimpl", "PROJECT", "Register"]

#: pluggy project name and entry-point group.
PROJECT = "beerpong"

hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)

#: ``register(name, factory, *, description="")``
Register = Callable[..., None]


@hookspec
def bp_register_simulators(register: Register) -> None:
    """Register simulators.

    Call ``register(name, factory, description=...)`` once per simulator.
    ``factory(**config)`` must return an object satisfying
    :class:`beerpong_core.protocols.Simulator`; ``config`` holds
    simulator-specific keyword options (the built-in ``drake`` simulator
    takes the fields of ``DrakeSimConfig``); ``factory(**sim.config())``
    should build the same simulator again, which is how ``bp replay`` and
    ``bp plot --throws`` rebuild a stored run's.  The factory is called only
    when a command needs the simulator, so it may import heavy dependencies.
    An optional ``animation_html(params, cup_position)`` returning
    ``(rollout, html)`` gives ``bp replay --html`` its animation.

    The simulator must be deterministic (equal parameters and cup give equal
    rollouts), must report a JSON-serialisable ``config()`` (the rollout
    store hashes it to keep runs from different physics apart) and must never
    raise for parameters a learner proposes: it returns a rollout with status
    ``invalid_parameters`` instead.  It should describe its scene with
    ``task()`` (a :class:`beerpong_core.task.Task`: cup geometry, table
    extent, episode length, parameter names), which learners receive, so a
    learner works unchanged on another simulator.  Check a simulator with
    :func:`beerpong_core.testing.check_simulator` (or ``bp plugins --check``).
    """


@hookspec
def bp_register_learners(register: Register) -> None:
    """Register learners (policy-search algorithms).

    Call ``register(name, cls, description=...)`` once per learner.  ``cls``
    is a class satisfying :class:`beerpong_core.protocols.Learner`, or
    ``beerpong_core.plugins.Lazy("package.module:Class")`` to defer importing
    it until a command needs it (a target that does not import is a clean
    error naming it).  The class needs a ``name``; its hyperparameters are
    its ``__init__`` keyword arguments, each with a default, declared in
    ``hyperparameters`` (name -> type; :class:`beerpong_core.learner.BaseLearner`
    reads them from the annotations), which is how ``bp learn --set
    key=value`` validates them; learned state lives in attributes ending in
    ``_``.  It may declare ``capabilities`` (``"warm_start"``: it uses stored
    rollouts, else ``--warm-start`` is refused; ``"model_file"``: it has
    ``load_model(path)`` for ``--model``) and ``batch_size``.  ``setup``
    receives the simulator's :class:`beerpong_core.task.Task` as ``task=``
    when it accepts that keyword.  Check a learner with
    :func:`beerpong_core.testing.check_learner` (or ``bp plugins --check``).
    """


@hookspec
def bp_register_scenarios(register: Register) -> None:
    """Register scenarios (where the cup stands for each rollout).

    Call ``register(name, factory, description=...)``.  ``factory(cup=...,
    cup_range=..., seed=..., **options)`` returns an object satisfying
    :class:`beerpong_core.protocols.Scenario`: ``cup`` is the ``--cup``
    distance (or the simulator's default, m), ``cup_range`` the simulator's
    ``(low, high)``, ``seed`` the run's seed.  ``options`` are the user's
    ``--scenario-set key=value``, validated first against the factory's
    ``options`` attribute (name -> type; none declared: none accepted).
    ``cup_distance(k)`` must stay inside ``cup_range``.  Check a scenario
    with :func:`beerpong_core.testing.check_scenario`.
    """


@hookspec
def bp_register_loggers(register: Register) -> None:
    """Register loggers: the experiment trackers of ``bp learn --log NAME`` and ``bp bench ... --log NAME``.

    Call ``register(name, factory, description=...)``.  ``factory(target)``
    returns a logger satisfying :class:`beerpong_core.loggers.Logger`;
    ``target`` is the text after ``=`` in ``--log NAME=TARGET`` (a tracking
    URI, a directory), None when the user gave none.  The factory may be a
    ``Lazy("package.module:Class")``, and should import the tracker's library
    itself (a missing one: raise a
    :class:`~beerpong_core.errors.ConfigError` naming what to install), so
    ``bp --help`` never imports it.

    A logger implements the tracker's primitives only: ``start_run(name,
    params, *, parent=None)`` returns a run with ``log_metrics(metrics,
    step)``, ``log_text(key, text)``, ``log_artifact(path)`` and
    ``end(status)``.  What is logged (every rollout's reward, success and
    ``d2`` at its step, the run spec as ``params``, the summary, the store and
    the figures) is decided once, by :mod:`beerpong_core.loggers.tracking`,
    for every logger alike.  A logger that raises is dropped for the rest of
    the command with a warning; the run goes on and its store keeps every
    rollout.  Check a logger with :func:`beerpong_core.loggers.checks.check_logger`.
    """


@hookspec
def bp_register_commands(cli: Any) -> None:
    """Add commands to the ``bp`` command line.

    ``cli`` is the root :class:`click.Group`; add commands or groups with
    ``cli.add_command(...)`` or the ``@cli.command()`` decorator.  Keep the
    command's module imports light: heavy imports belong inside the command
    function, so ``bp --help`` stays fast.  The learners' distribution adds
    the ``bp gp`` group this way.
    """
