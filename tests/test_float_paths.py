"""The other machines' float paths that .ci/run asks for are the ones taken (else it tests the native paths twice).

Runs with the shipped-data tests (marker ``shipped_data``): when ``NPY_DISABLE_CPU_FEATURES`` or
``OPENBLAS_CORETYPE`` is set, numpy must have dropped those dispatch targets and OpenBLAS must use that
core's kernels; without them there is nothing to check.
"""

from __future__ import annotations

import os

import pytest

pytestmark = pytest.mark.shipped_data


def test_numpy_dispatches_none_of_the_disabled_features():
    disabled = os.environ.get("NPY_DISABLE_CPU_FEATURES", "").replace(",", " ").split()
    if not disabled:
        pytest.skip("NPY_DISABLE_CPU_FEATURES is not set: numpy's native paths")
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    unknown = [name for name in disabled if name not in __cpu_dispatch__]
    assert not unknown, (f"numpy {__import__('numpy').__version__} dispatches no target named {unknown} (its "
                         f"targets: {list(__cpu_dispatch__)}): the setting changes nothing, fix .ci/run")
    taken = [name for name in disabled if __cpu_features__[name]]
    assert not taken, f"numpy still dispatches {taken}"


def test_openblas_uses_the_asked_core():
    core = os.environ.get("OPENBLAS_CORETYPE")
    if not core:
        pytest.skip("OPENBLAS_CORETYPE is not set: OpenBLAS's native kernels")
    threadpoolctl = pytest.importorskip("threadpoolctl")
    import numpy  # noqa: F401 - loads numpy's OpenBLAS

    cores = {info.get("architecture") for info in threadpoolctl.threadpool_info()
             if info.get("internal_api") == "openblas"}
    assert cores and {c.lower() for c in cores} == {core.lower()}, (cores, core)
