"""The paper's One Step PILCO as printed (sections 2.4 and 3.1.3): the learner ``osp-paper``.

:class:`~.osp.OneStepPilco` with every addition of ``osp`` switched off, so
that each addition's worth can be measured against the method itself
(``docs/results.md``, "OSP: what each addition is worth"):

* one GP on ``d2``, the y of the second bounce (``target="d2"``), fitted on
  every rollout, a failure at ``d2 = 0`` (``d2_data="all"``,
  ``late_bounce="zero"``), the SE-ARD kernel's hyperparameters by maximum
  marginal likelihood without a prior (``length_scale_prior=0``);
* the noise schedule of 3.1.3 (the noise grows with the data; ``osp``'s);
* one rollout to start (``n_initial=1``: the initial guess);
* the next parameters by SQP on ``F(mu, var) + kappa^2 V[r]`` from the best
  executed throw and from ``theta_best + N(0, 0.035 I)`` (``n_seeds=1``,
  ``start_var=0.035``), within the safe bounds only (``trust_region=0``), no
  bound on the model's uncertainty (``max_sd=0``), SciPy's default of 100
  SLSQP iterations;
* the distance rule: a solution farther than ``max_distance`` from the data
  is not executed but enters the model at ``d2 = 0``, and SQP runs again;
* no constraint models (``first_bounce_margin=0``, ``deadline=0``,
  ``release_window=0``, ``branch_models=False``), no nudge of a repeated
  plan (``min_step=0``), and a warm start fits every stored rollout
  (``warm_start_max=0``).

Two choices the paper leaves open keep ``osp``'s values: SLSQP maximises
``log J`` (``log_scale``: the same maximiser, without ``J``'s underflow far
from the data) and the GP hyperparameters are re-optimised every
``refit_every`` = 5 rollouts.  Every field is still a hyperparameter:
``--set`` turns any addition back on.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from .osp import OneStepPilco

__all__ = ["PaperPilco"]


@dataclass(eq=False, repr=False)
class PaperPilco(OneStepPilco):
    """One Step PILCO as the paper prints it (see the module docstring)."""

    name: ClassVar[str] = "osp-paper"

    target: str = "d2"
    d2_data: str = "all"
    late_bounce: str = "zero"
    length_scale_prior: float = 0.0
    n_initial: int = 1
    n_seeds: int = 1
    trust_region: float = 0.0
    max_sd: float = 0.0
    sqp_max_iter: int = 100
    first_bounce_margin: float = 0.0
    deadline: float | None = 0.0
    release_window: float = 0.0
    branch_models: bool = False
    min_step: float = 0.0
    warm_start_max: int = 0
