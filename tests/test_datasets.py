"""The shipped datasets are real, current and usable as the README says."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("pydrake")

from click.testing import CliRunner

from beerpong_core.cli import cli
from beerpong_core.store import config_hash, open_store

DATA = Path(__file__).resolve().parents[1] / "datasets"


def test_run42_was_recorded_by_this_simulator_configuration(drake_sim):
    with open_store(DATA / "run42.h5") as store:
        runs = store.runs()
        rollouts = store.rollouts()
    assert len(runs) >= 2 and 200 <= len(rollouts) <= 1000
    assert {r.metadata["simulator_config_hash"] for r in runs} == {config_hash(drake_sim.config())}, \
        "the simulator's defaults changed: regenerate datasets/run42.h5 with datasets/make_run42.sh"
    cups = {round(float(r.cup_position[1]), 3) for r in rollouts}
    assert len(cups) >= 3
    assert (DATA / "run42.h5").stat().st_size < 5_000_000


@pytest.mark.shipped_data
def test_warm_start_from_run42_works_out_of_the_box(tmp_path):
    result = CliRunner().invoke(cli, ["learn", "--plugin", "osp", "--warm-start", str(DATA / "run42.h5"),
                                      "--cup", "3.1", "--rollouts", "2", "--out", str(tmp_path / "w.h5"),
                                      "--quiet", "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output.strip().splitlines()[-1])
    assert summary["rollouts"] == 2


def test_the_regeneration_script_names_the_file_it_writes():
    script = (DATA / "make_run42.sh").read_text()
    assert "datasets/run42.h5" in script and "bp learn" in script


@pytest.mark.shipped_data
@pytest.mark.parametrize("cup", [2.15, 2.8, 3.45])
def test_the_shipped_fits_answer_the_first_warm_throw(cup, monkeypatch):
    """datasets/run42.gp-fits.json holds every GP fit of OSP's first throw from run42.h5 (seed 0): none is computed,
    on any machine (the keys do not see the last bits a CPU's SIMD paths change: fit_cache.quantized).

    Fails when OSP's or the GP's code changed what it fits: regenerate with python datasets/make_run42_fits.py.
    """
    from beerpong_core.experiment import Experiment

    monkeypatch.setenv("BEERPONG_CACHE_DIR", "off")  # the shipped file only
    exp = Experiment(learner="osp", cup=cup, seed=0, warm_start=[str(DATA / "run42.h5")]).build()
    exp.learner_.ask(exp.simulator_.cup_position(cup))
    cache = exp.learner_.fit_cache_
    assert cache.hits >= 4 and cache.misses == 0, (
        f"{cache.misses} fits of the first throw are not in datasets/run42.gp-fits.json: "
        "regenerate it with python datasets/make_run42_fits.py")


@pytest.mark.slow
@pytest.mark.shipped_data
def test_the_shipped_fits_give_the_first_warm_throw_a_fit_gives(tmp_path, monkeypatch):
    """A hit is a fit made on another machine: the first throw it plans is the one the fits computed here plan,
    within 1e-8 rad (measured: bit for bit on the machine that made the file, within 1e-11 on other SIMD and BLAS
    paths; docs/results.md, "Reproducibility")."""
    import shutil

    import numpy as np

    from beerpong_core.experiment import Experiment

    monkeypatch.setenv("BEERPONG_CACHE_DIR", "off")
    bare = tmp_path / "run42.h5"
    shutil.copy(DATA / "run42.h5", bare)  # without its fits file beside it: every fit is computed
    cup = 2.8
    firsts = []
    for source in (DATA / "run42.h5", bare):
        exp = Experiment(learner="osp", cup=cup, seed=0, warm_start=[str(source)]).build()
        firsts.append(exp.learner_.ask(exp.simulator_.cup_position(cup))[0])  # (15,)
        cache = exp.learner_.fit_cache_
    assert cache.hits == 0 and cache.misses >= 4  # the second really fitted
    assert np.max(np.abs(firsts[0] - firsts[1])) <= 1e-8
