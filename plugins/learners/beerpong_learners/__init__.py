"""The built-in learners (FD, PoWER, OSP, osp-paper, osp-physics), registered through the ``beerpong`` entry points.

Importing this package is cheap: each learner module is imported when a
command first needs it (:class:`beerpong_core.plugins.Lazy`).
"""

from __future__ import annotations

from beerpong_core.hookspecs import hookimpl
from beerpong_core.plugins import Lazy


@hookimpl
def bp_register_learners(register) -> None:
    register("fd", Lazy("beerpong_learners.fd:FiniteDifferenceLearner"),
             description="finite-difference gradient sampling (the paper's 2.2)")
    register("power", Lazy("beerpong_learners.power:PowerLearner"),
             description="PoWER: reward-weighted exploration, reuse of the best rollouts (2.3)")
    register("osp", Lazy("beerpong_learners.osp:OneStepPilco"),
             description="One Step PILCO: GP forward model of d2, SQP on the expected reward (2.4)")
    register("osp-paper", Lazy("beerpong_learners.osp_paper:PaperPilco"),
             description="One Step PILCO as the paper prints it (2.4, 3.1.3): every addition of osp off")
    register("osp-physics", Lazy("beerpong_learners.osp_physics:PhysicsPilco"),
             description="One Step PILCO on a physics-informed model: the robot's kinematics, release, flight and "
                         "bounce, plus a GP on the residual")


@hookimpl
def bp_register_commands(cli) -> None:
    from .gp_cli import gp_group

    cli.add_command(gp_group)
