"""beerpong-cmaes: a CMA-ES learner, registered through the ``beerpong`` entry point ``cmaes``.

Importing this module is cheap: the learner (and ``cma``) is imported only
when a command needs it (:class:`beerpong_core.plugins.Lazy`), so ``bp --help``
stays fast.
"""

from __future__ import annotations

from beerpong_core.hookspecs import hookimpl
from beerpong_core.plugins import Lazy

__version__ = "0.1.0"


@hookimpl
def bp_register_learners(register) -> None:
    register("cmaes", Lazy("beerpong_cmaes.learner:CmaesLearner"),
             description="CMA-ES (pycma): a covariance-adapting evolution strategy on the reward")
