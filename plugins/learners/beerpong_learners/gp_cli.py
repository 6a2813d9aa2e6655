"""The ``bp gp`` command group, added to ``bp`` by this distribution through ``bp_register_commands``.

``bp gp fit`` fits the OSP forward model (GP of d2) on stored rollouts and
reports how well it predicts held-out rollouts; ``bp gp plot`` draws predicted
against observed d2.  Heavy imports happen inside the commands.
"""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Any

import click

from beerpong_core.errors import ConfigError

if TYPE_CHECKING:
    from beerpong_core.rollout import Rollout


def _load_data(paths, allow_mixed: bool, target: str = "rim"):
    """The forward model's data in ``paths``: a :class:`ModelData`."""
    import numpy as np

    from beerpong_core.store import open_store

    from .osp import OneStepPilco

    rollouts, hashes, metadata = [], set(), None
    for path in paths:
        with open_store(path) as store:
            for run in store.runs():
                hashes.add(run.metadata.get("simulator_config_hash"))
                metadata = metadata or dict(run.metadata)
                rollouts.extend(store.rollouts(run=run.run_id))
    if len(hashes) > 1 and not allow_mixed:
        raise ConfigError(f"the files mix rollouts of {len(hashes)} simulator configurations "
                          f"({', '.join(sorted(map(str, hashes)))})",
                          "fit on data of one configuration, or pass --allow-mixed-sim")
    task = _task_of_run(metadata) if metadata else None
    # the data OSP's forward model is fitted on, with OSP's default settings and the scene's rim (docs/learners.md)
    rule = OneStepPilco(target=target, rim_height=None if task is None else task.rim_height).forward_target
    left_out: dict[str, int] = {}
    usable: list[Rollout] = []
    model: list[Rollout] = []
    for r in rollouts:
        # invalid_parameters records keep the non-finite values they were given: they carry no information
        reason: str | None
        if not np.all(np.isfinite(r.parameters)):
            reason = "parameters not finite"
        else:
            usable.append(r)
            reason = rule.left_out(r)  # the learner's own rule says why (osp_targets.forward_model_left_out)
            if reason is None:
                model.append(r)
                continue
        left_out[reason] = left_out.get(reason, 0) + 1
    if len(model) < 3:
        raise ConfigError(f"only {len(model)} usable rollouts in {', '.join(paths)} (finite parameters, "
                          "first contact on the table)", "a GP needs at least 3 such rollouts")
    X = np.array([r.parameters for r in model])  # (n, P)
    y = np.array([rule.value(r) for r in model])  # (n,)
    # the simulator's names when they are the rollouts' (a store may hold fewer or more parameters than they name)
    given = list(task.parameter_names or ()) if task is not None else []
    names = given if given and len(given) == X.shape[1] else [f"theta_{i}" for i in range(X.shape[1])]
    return ModelData(X, y, usable, left_out, target, rule.rim_height, names, len(rollouts))


class ModelData:
    """What ``bp gp`` fits: ``X`` (n, P), ``y`` (n,), the usable rollouts (the model's and the others), the rest's
    reasons, the target's name and rim height, and the parameter names."""

    def __init__(self, X, y, usable, left_out, target, rim_height, names, n_total) -> None:
        self.X, self.y, self.usable, self.left_out = X, y, usable, left_out
        self.target, self.rim_height, self.names, self.n_total = target, rim_height, names, n_total

    @property
    def target_text(self) -> str:
        if self.target == "rim":
            return (f"where the ball, flying on from its first bounce, comes down through the cup's rim plane "
                    f"({self.rim_height:.3f} m above the cup position)")
        return "d2, where the second bounce comes down"


def _task_of_run(metadata: dict):
    """The Task of the simulator a run was recorded with (None when it cannot be rebuilt here)."""
    from beerpong_core.errors import BeerpongError
    from beerpong_core.executors import SimulatorSpec
    from beerpong_core.task import task_of

    try:
        return task_of(SimulatorSpec.of_run(metadata).build())
    except (BeerpongError, TypeError, ValueError):
        return None


def heldout_metrics(gp, X, y) -> dict:
    """Held-out RMSE (m) against the baseline of predicting the training mean, MSLL against the trivial model
    (0 is as good as it, negative better), the calibration of the predicted std, and a verdict in words."""
    import numpy as np

    mu, var = gp.predict(X, include_noise=True)
    std = np.sqrt(np.maximum(var, 1e-300))
    err = y - mu
    # MSLL: negative log predictive density minus that of the trivial model N(mean(train), var(train))
    nlpd = 0.5 * np.log(2 * np.pi * std**2) + 0.5 * (err / std) ** 2
    y_train = gp.y_
    m0, v0 = float(np.mean(y_train)), float(np.var(y_train)) + 1e-12
    nlpd0 = 0.5 * np.log(2 * np.pi * v0) + 0.5 * (y - m0) ** 2 / v0
    z = np.abs(err) / std
    out: dict[str, Any] = {"n": int(len(y)), "rmse": float(np.sqrt(np.mean(err**2))),
                           "rmse_baseline": float(np.sqrt(np.mean((y - m0) ** 2))),
                           "msll": float(np.mean(nlpd - nlpd0)),
                           "within_1std": float(np.mean(z <= 1.0)), "within_2std": float(np.mean(z <= 2.0))}
    out["verdict"] = _verdict(out)
    return out


def _verdict(h: dict) -> str:
    ratio = h["rmse"] / max(h["rmse_baseline"], 1e-12)
    if ratio < 0.2:
        accuracy = f"predicts held-out throws well (error {100 * ratio:.0f}% of the baseline's)"
    elif ratio < 0.6:
        accuracy = f"predicts held-out throws roughly (error {100 * ratio:.0f}% of the baseline's)"
    else:
        accuracy = f"barely beats predicting the mean (error {100 * ratio:.0f}% of the baseline's): more data needed"
    if h["within_2std"] < 0.8:
        calibration = "overconfident: fewer held-out throws within 2 std than the 95% a calibrated model has"
    elif h["within_1std"] > 0.9:
        calibration = "underconfident: its std is wider than its errors"
    else:
        calibration = "its std is about right"
    return f"{accuracy}; {calibration}"


def _refuse_overwriting(path: str, kind: str) -> None:
    """Refuse to write over an existing file unless it is positively one of ours of ``kind`` ("model" or "png").

    A rollout store a writer holds (or a killed writer left) refuses a plain
    HDF5 open; a truncated file, a text file or an empty one is no model
    either: in every such case the file is left alone and the user told.
    """
    from pathlib import Path

    p = Path(path)
    if not p.exists():
        return
    fix = "give the output a file name of its own (or delete the file first if you mean to replace it)"
    if p.is_dir():
        raise ConfigError(f"--out {path!r} is a directory", fix)
    if kind == "png":
        with open(p, "rb") as f:
            if f.read(8) == b"\x89PNG\r\n\x1a\n":
                return
        raise ConfigError(f"--out {path!r} exists and is not a PNG image; writing the plot there would destroy it", fix)
    import h5py

    from .gp import FORMAT_NAME

    try:
        with h5py.File(p, "r") as f:
            found = _attr(f.attrs.get("format"))
    except OSError as exc:
        raise ConfigError(f"--out {path!r} exists and is not a GP model file written by 'bp gp fit' "
                          f"(it cannot be read as one: {str(exc).splitlines()[0]}); it is left as it is", fix) from None
    if found == FORMAT_NAME:
        return
    what = "a rollout store" if found == "beerpong-rollouts" else "an HDF5 file that is no GP model"
    raise ConfigError(f"--out {path!r} is {what}; saving the model there would destroy it", fix)


def _attr(value) -> str:
    return value.decode() if isinstance(value, bytes) else str(value) if value is not None else ""


@click.group("gp")
def gp_group() -> None:
    """Fit and inspect OSP's forward model (a GP of where the ball comes down) offline."""


@gp_group.command("fit")
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("-o", "--out", type=click.Path(dir_okay=False), default=None,
              help="Save the model, refitted on every rollout, with the rollouts it came from (bp learn --model).")
@click.option("--holdout", type=click.FloatRange(0.0, 0.9), default=0.2, show_default=True,
              help="Fraction of rollouts held out to measure the prediction error.")
@click.option("--target", type=click.Choice(["rim", "d2"]), default="rim", show_default=True,
              help="What the model predicts: OSP's default, the rim-plane crossing, or d2 (--set target=d2).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seeds the holdout split and the restarts.")
@click.option("--restarts", type=click.IntRange(min=0), default=3, show_default=True,
              help="Random restarts of the likelihood optimiser.")
@click.option("--allow-mixed-sim", is_flag=True, help="Accept files recorded with different simulator configurations.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
def gp_fit(files, out, holdout, target, seed, restarts, allow_mixed_sim, as_json) -> None:
    """Fit OSP's forward model on stored rollouts, report its held-out error, and save it.

    \b
    Examples:
      bp gp fit datasets/run42.h5
      bp gp fit datasets/run42.h5 more.h5 --holdout 0.3 --out model.h5
      bp learn --plugin osp --model model.h5 --cup 3.0 --rollouts 10
    """
    import numpy as np

    from .gp import GaussianProcess

    if not math.isfinite(holdout):
        raise ConfigError(f"--holdout {holdout}: not a fraction", "give a fraction in [0, 0.9], e.g. --holdout 0.2")
    if out is not None:
        _refuse_overwriting(out, "model")
    data = _load_data(files, allow_mixed_sim, target)
    X, y = data.X, data.y
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(y))
    n_test = int(round(holdout * len(y)))
    test, train = order[:n_test], order[n_test:]
    gp = GaussianProcess(n_restarts=restarts, random_state=seed, noise_floor=1e-6)
    gp.fit(X[train], y[train])
    report = {"target": data.target, "target_description": data.target_text, "rollouts": data.n_total,
              "n_usable": len(data.usable), "n_model": int(len(y)), "left_out": data.left_out,
              "n_train": int(len(train)), "y_std": float(np.std(y)), **_hyperparameters(gp, data.names)}
    if n_test:
        report["heldout"] = heldout_metrics(gp, X[test], y[test])
    if out is not None:
        if n_test:  # the saved model: every rollout, its hyperparameters refitted from those found above
            gp.fit(X, y, n_restarts=0)
        from .model_file import save_model_file

        report["saved"] = out
        report["saved_model"] = {"n": int(len(y)), **_hyperparameters(gp, data.names)}
        save_model_file(out, gp, data.usable, target=data.target, rim_height=data.rim_height, report=report)
    if as_json:
        click.echo(json.dumps(report))
        return
    _print_report(report)


def _hyperparameters(gp, names) -> dict:
    return {"signal_variance": float(gp.signal_variance_), "noise_std": float(math.sqrt(gp.noise_variance_)),
            "length_scales": gp.length_scales_.tolist(), "parameter_names": list(names)}


def _print_report(report: dict) -> None:
    click.echo(f"target: {report['target']}, {report['target_description']}")
    left = report["left_out"]
    click.echo(f"rollouts: {report['rollouts']}, of which {report['n_model']} are the model's data"
               + ("; left out: " + ", ".join(f"{n} {why}" for why, n in sorted(left.items(), key=lambda kv: -kv[1]))
                  if left else ""))
    click.echo(f"fitted on {report['n_train']} rollouts: signal std {math.sqrt(report['signal_variance']):.3f} m, "
               f"noise std {report['noise_std']:.4f} m (the target's own std: {report['y_std']:.3f} m)")
    pairs = sorted(zip(report["parameter_names"], report["length_scales"], strict=True), key=lambda p: p[1])
    click.echo("length-scales (shortest first: the parameters the target depends on most):")
    for name, value in pairs:
        click.echo(f"  {name:<28} {value:.3g}")
    if "heldout" in report:
        h = report["heldout"]
        click.echo(f"held out {h['n']}: RMSE {h['rmse']:.3f} m (predicting the mean: {h['rmse_baseline']:.3f} m), "
                   f"MSLL {h['msll']:+.3f} (the trivial model: 0, lower is better), "
                   f"within 1 std {100 * h['within_1std']:.0f}% (68% if calibrated), "
                   f"within 2 std {100 * h['within_2std']:.0f}% (95%)")
        click.echo(f"verdict: the model {h['verdict']}")
    if "saved" in report:
        m = report["saved_model"]
        click.echo(f"saved to {report['saved']}: refitted on all {m['n']} rollouts (noise std {m['noise_std']:.4f} m), "
                   f"with the {report['n_usable']} usable rollouts for bp learn --model")


@gp_group.command("plot")
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("-o", "--out", type=click.Path(dir_okay=False), default="gp.png", show_default=True,
              help="PNG file to write.")
@click.option("--holdout", type=click.FloatRange(0.05, 0.9), default=0.2, show_default=True,
              help="Fraction of a store's rollouts held out and plotted (a model file: leave-one-out instead).")
@click.option("--target", type=click.Choice(["rim", "d2"]), default="rim", show_default=True,
              help="What the model predicts (stores only; a model file says it itself).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seeds the holdout split and the restarts.")
@click.option("--allow-mixed-sim", is_flag=True, help="Accept files recorded with different simulator configurations.")
def gp_plot(files, out, holdout, target, seed, allow_mixed_sim) -> None:
    """Plot predicted against observed targets (2-std bars): held-out rollouts of stores, or a saved model's
    leave-one-out predictions.

    \b
    Examples:
      bp gp plot datasets/run42.h5 -o gp.png
      bp gp plot model.h5 -o model.png       a file written by bp gp fit --out
    """
    import numpy as np

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ConfigError("bp gp plot needs matplotlib", "pip install matplotlib") from None
    from .gp import GaussianProcess

    if not math.isfinite(holdout):
        raise ConfigError(f"--holdout {holdout}: not a fraction",
                          "give a fraction in [0.05, 0.9], e.g. --holdout 0.2")
    _refuse_overwriting(out, "png")
    model = _model_file_or_none(files)
    if model is not None:
        gp, what = model
        observed, mu, var = _leave_one_out(gp)
        rmse = float(np.sqrt(np.mean((observed - mu) ** 2)))
        title = f"{what} model: leave-one-out RMSE {rmse:.3f} m on its {len(observed)} points"
    else:
        data = _load_data(files, allow_mixed_sim, target)
        X, y = data.X, data.y
        order = np.random.default_rng(seed).permutation(len(y))
        n_test = max(1, int(round(holdout * len(y))))
        test, train = order[:n_test], order[n_test:]
        gp = GaussianProcess(n_restarts=3, random_state=seed).fit(X[train], y[train])
        mu, var = gp.predict(X[test], include_noise=True)
        observed = y[test]
        m = heldout_metrics(gp, X[test], observed)
        what = data.target
        title = f"{what} model: RMSE {m['rmse']:.3f} m on {m['n']} held-out rollouts (mean: {m['rmse_baseline']:.3f} m)"
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    ax.errorbar(observed, mu, yerr=2 * np.sqrt(var), fmt="o", ms=3, alpha=0.7, label="prediction (2 std)")
    lo, hi = float(min(observed.min(), mu.min())), float(max(observed.max(), mu.max()))
    ax.plot([lo, hi], [lo, hi], "k--", lw=1, label="ideal")
    ax.set_xlabel(f"observed {what} (m)")
    ax.set_ylabel(f"predicted {what} (m)")
    ax.set_title(title, fontsize=9)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    click.echo(f"wrote {out}")


def _model_file_or_none(files):
    """``(gp, target name)`` when ``files`` is one model file of bp gp fit, else None (stores)."""
    import h5py

    from .gp import FORMAT_NAME
    from .model_file import load_model_file

    if len(files) != 1:
        return None
    try:
        with h5py.File(files[0], "r") as f:
            if _attr(f.attrs.get("format")) != FORMAT_NAME:
                return None
    except OSError:
        return None  # a store a writer holds, or no HDF5 file: the store reader says what it is
    try:
        gp, _, info = load_model_file(files[0])
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise ConfigError(f"{files[0]!r} is a damaged GP model file: {exc}",
                          "write it again with bp gp fit --out") from None
    if gp.X_ is None:
        raise ConfigError(f"{files[0]!r} holds an unfitted model", "write it again with bp gp fit --out")
    return gp, info.get("target") or "d2"


def _leave_one_out(gp):
    """``(y, mu, var)`` (n,) each: the exact leave-one-out predictions of a fitted GP (Rasmussen & Williams 5.12)."""
    import numpy as np
    from scipy.linalg import cho_solve

    inv = cho_solve((gp.L_, True), np.eye(gp.L_.shape[0]))  # (n, n) K^-1 in normalised units
    d = np.diag(inv)
    mu_n = gp._yn - gp.alpha_ / d  # (n,)
    var_n = 1.0 / d
    return gp.y_, gp.y_mean_ + gp.y_scale_ * mu_n, var_n * gp.y_scale_**2
