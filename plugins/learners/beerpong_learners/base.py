"""Deprecated: :class:`BaseLearner` lives in :mod:`beerpong_core.learner` (a third-party learner needs only beerpong-core)."""

from __future__ import annotations

import warnings

from beerpong_core.learner import BaseLearner

__all__ = ["BaseLearner"]

warnings.warn("beerpong_learners.base is deprecated: import BaseLearner from beerpong_core.learner",
              DeprecationWarning, stacklevel=2)
