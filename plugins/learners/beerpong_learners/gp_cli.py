"""The ``bp gp`` command group, added to ``bp`` by this distribution through ``bp_register_commands``.

``bp gp fit`` fits the OSP forward model (GP of d2) on stored rollouts and
reports how well it predicts held-out rollouts; ``bp gp plot`` draws predicted
against observed d2.  Heavy imports happen inside the commands.
"""

from __future__ import annotations

import json
import math

import click

from beerpong_core.errors import ConfigError


def _load_data(paths, allow_mixed: bool):
    import numpy as np

    from beerpong_core.store import open_store

    from .osp import OneStepPilco

    rollouts, hashes = [], set()
    for path in paths:
        with open_store(path) as store:
            for run in store.runs():
                hashes.add(run.metadata.get("simulator_config_hash"))
                rollouts.extend(store.rollouts(run=run.run_id))
    # invalid_parameters records keep the non-finite values they were given: they carry no information
    rollouts = [r for r in rollouts if np.all(np.isfinite(r.parameters))]
    if len(hashes) > 1 and not allow_mixed:
        raise ConfigError(f"the files mix rollouts of {len(hashes)} simulator configurations ({', '.join(sorted(map(str, hashes)))})",
                          "fit on data of one configuration, or pass --allow-mixed-sim")
    # the data OSP's forward model is fitted on, with OSP's default settings (docs/learners.md)
    osp = OneStepPilco()
    rollouts = [r for r in rollouts if osp.in_model(r)]
    if len(rollouts) < 3:
        raise ConfigError(f"only {len(rollouts)} usable rollouts in {', '.join(paths)} (finite parameters, "
                          "first contact on the table)", "a GP needs at least 3 such rollouts")
    X = np.array([r.parameters for r in rollouts])  # (n, 15)
    y = np.array([osp.model_value(r) for r in rollouts])  # (n,)
    return X, y


def heldout_metrics(gp, X, y) -> dict:
    """RMSE (m), mean standardised log loss and the calibration of the predicted std on held-out data."""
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
    return {"n": int(len(y)), "rmse": float(np.sqrt(np.mean(err**2))), "msll": float(np.mean(nlpd - nlpd0)),
            "within_1std": float(np.mean(z <= 1.0)), "within_2std": float(np.mean(z <= 2.0))}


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
    """Fit and inspect the OSP forward model (a GP of d2) offline."""


@gp_group.command("fit")
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--out", type=click.Path(dir_okay=False), default=None, help="Save the fitted model (HDF5) for bp learn --model.")
@click.option("--holdout", type=click.FloatRange(0.0, 0.9), default=0.2, show_default=True,
              help="Fraction of rollouts held out to measure the prediction error.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seeds the holdout split and the restarts.")
@click.option("--restarts", type=int, default=3, show_default=True, help="Random restarts of the likelihood optimiser.")
@click.option("--allow-mixed-sim", is_flag=True, help="Accept files recorded with different simulator configurations.")
@click.option("--json", "as_json", is_flag=True, help="Print hyperparameters and metrics as JSON.")
def gp_fit(files, out, holdout, seed, restarts, allow_mixed_sim, as_json) -> None:
    """Fit the forward model theta -> d2 on stored rollouts and report held-out error.

    \b
    Examples:
      bp gp fit datasets/run42.h5
      bp gp fit datasets/run42.h5 more.h5 --holdout 0.3 --out model.h5
      bp learn --plugin osp --model model.h5 --cup 3.0 --rollouts 10
    """
    import numpy as np

    from .gp import GaussianProcess

    X, y = _load_data(files, allow_mixed_sim)
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(y))
    n_test = int(round(holdout * len(y)))
    test, train = order[:n_test], order[n_test:]
    gp = GaussianProcess(n_restarts=restarts, random_state=seed, noise_floor=1e-6)
    gp.fit(X[train], y[train])
    report = {"n_train": int(len(train)), "signal_variance": float(gp.signal_variance_),
              "noise_std": float(math.sqrt(gp.noise_variance_)), "length_scales": gp.length_scales_.tolist()}
    if n_test:
        report["heldout"] = heldout_metrics(gp, X[test], y[test])
    if out is not None:
        _refuse_overwriting(out, "model")
        if n_test:  # the saved model uses every rollout, with the hyperparameters found above
            gp.set_data(X, y)
        gp.save(out)
        report["saved"] = out
    if as_json:
        click.echo(json.dumps(report))
        return
    click.echo(f"fitted on {report['n_train']} rollouts: signal std {math.sqrt(report['signal_variance']):.3f} m, "
               f"noise std {report['noise_std']:.4f} m")
    click.echo("length-scales: " + " ".join(f"{v:.3g}" for v in report["length_scales"]))
    if n_test:
        h = report["heldout"]
        click.echo(f"held out {h['n']}: RMSE {h['rmse']:.3f} m, MSLL {h['msll']:+.3f}, "
                   f"within 1 std {100 * h['within_1std']:.0f}% (68% if calibrated), "
                   f"within 2 std {100 * h['within_2std']:.0f}% (95%)")
    if out is not None:
        click.echo(f"saved to {out}")


@gp_group.command("plot")
@click.argument("files", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--out", type=click.Path(dir_okay=False), default="gp.png", show_default=True, help="PNG file to write.")
@click.option("--holdout", type=click.FloatRange(0.05, 0.9), default=0.2, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--allow-mixed-sim", is_flag=True)
def gp_plot(files, out, holdout, seed, allow_mixed_sim) -> None:
    """Plot predicted against observed d2 (with 2-std error bars) for held-out rollouts."""
    import numpy as np

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ConfigError("bp gp plot needs matplotlib", "pip install matplotlib") from None
    from .gp import GaussianProcess

    _refuse_overwriting(out, "png")
    X, y = _load_data(files, allow_mixed_sim)
    order = np.random.default_rng(seed).permutation(len(y))
    n_test = max(1, int(round(holdout * len(y))))
    test, train = order[:n_test], order[n_test:]
    gp = GaussianProcess(n_restarts=3, random_state=seed).fit(X[train], y[train])
    mu, var = gp.predict(X[test], include_noise=True)
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.errorbar(y[test], mu, yerr=2 * np.sqrt(var), fmt="o", ms=3, alpha=0.7, label="held out (2 std)")
    lo, hi = float(min(y.min(), mu.min())), float(max(y.max(), mu.max()))
    ax.plot([lo, hi], [lo, hi], "k--", lw=1, label="ideal")
    m = heldout_metrics(gp, X[test], y[test])
    ax.set_xlabel("observed d2 (m)")
    ax.set_ylabel("predicted d2 (m)")
    ax.set_title(f"GP forward model: RMSE {m['rmse']:.3f} m on {m['n']} held-out rollouts", fontsize=10)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    click.echo(f"wrote {out}")
