"""beerpong: learning robot throwing skills by policy search.

The core distribution holds the protocols (:mod:`beerpong_core.protocols`),
the DMP policy (:mod:`beerpong_core.dmp`), the rollout record
(:mod:`beerpong_core.rollout`), the HDF5 store (:mod:`beerpong_core.store`),
the plugin manager (:mod:`beerpong_core.plugins`, hooks in
:mod:`beerpong_core.hookspecs`), the experiment assembly
(:mod:`beerpong_core.experiment`), the learner base class
(:mod:`beerpong_core.learner`), the conformance kit
(:mod:`beerpong_core.testing`) and the ``bp`` command line.

Importing this package is cheap: it never imports Drake, and numpy only when
one of the names below is first used (so ``bp`` answers Ctrl-C at once).
"""

from .errors import BeerpongError, ConfigError, PluginError, StoreError

__all__ = ["__version__", "Rollout", "Bounce", "N_PARAMS", "BeerpongError", "ConfigError", "PluginError", "StoreError"]


def __getattr__(name: str):
    if name == "__version__":  # looked up on first use: bp's first lines stay cheap (beerpong_core.__main__)
        from importlib.metadata import PackageNotFoundError, version

        try:
            value = version("beerpong-core")
        except PackageNotFoundError:  # running from a source tree without install
            value = "0.0.0+unknown"
        globals()["__version__"] = value
        return value
    if name in ("Rollout", "Bounce", "N_PARAMS"):
        from . import rollout

        return getattr(rollout, name)
    raise AttributeError(f"module 'beerpong_core' has no attribute {name!r}")
