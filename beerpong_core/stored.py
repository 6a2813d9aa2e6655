"""Naming what a store holds: a run, a row, the best throw, ``STORE[:RUN[:ROW]]``; a stored run's simulator.

What ``bp throw --from``, ``bp replay``, ``bp plot``, ``bp store best`` and
``bp rerun`` share, as library functions:

* :func:`run_id` turns ``"run-0002"`` or ``"2"`` into a run of the store;
* :func:`rows` lists ``(run id, row within its run, rollout)``;
* :func:`parse_ref` splits ``STORE[:RUN[:ROW]]`` (a path may hold colons);
* :func:`stored_rollout` gives a row, or the best throw of a run or store;
* :func:`best_throw` the best throw with filters, as the record
  ``bp throw --params`` takes;
* :func:`simulator_of_run` rebuilds a run's simulator from its stored
  configuration.

Rows are always counted within their run (what ``STORE:RUN:ROW`` names),
whatever filter chose them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .errors import BeerpongError, ConfigError

__all__ = ["run_id", "rows", "best_row", "parse_ref", "stored_rollout", "best_throw", "run_state",
           "simulator_of_run"]


def run_id(store: Any, path: str, text: str | None, what: str = "") -> str | None:
    """The run id ``text`` names ("run-0002" or "2"), checked to be in ``store``; None when none is named."""
    if text is None:
        return None
    text = str(text)
    wanted = f"run-{int(text):04d}" if text.isdigit() else text
    runs = [r.run_id for r in store.runs()]
    if wanted not in runs:
        raise ConfigError(f"{what}{path!r} has no run {text!r}", f"use one of: {', '.join(runs) or 'none'}")
    return wanted


def rows(store: Any, run: str | None) -> list[tuple[str, int, Any]]:
    """``(run id, row within its run, rollout)`` of every stored rollout, or of run ``run``'s only."""
    return [(info.run_id, row, r) for info in store.runs() if run in (None, info.run_id)
            for row, r in enumerate(store.rollouts(run=info.run_id))]


def best_row(candidates: list[tuple[str, int, Any]]) -> tuple[str, int, Any]:
    """The row with the highest reward (the first of equals)."""
    return max(candidates, key=lambda row: row[2].reward)


def parse_ref(text: str, option: str = "--from", rows_allowed: bool = True) -> tuple[str, str | None, str | None]:
    """``(path, run, row)`` of ``STORE[:RUN[:ROW]]`` (``STORE[:RUN]`` without ``rows_allowed``).

    The longest prefix that exists is the store (a path may hold colons); what follows are at most one or two
    fields, else a :class:`ConfigError`.
    """
    form = "STORE[:RUN[:ROW]]" if rows_allowed else "STORE[:RUN]"
    if Path(text).exists():
        return text, None, None
    parts = text.split(":")
    for k in range(1, len(parts)):
        head, tail = ":".join(parts[:-k]), parts[-k:]
        if Path(head).exists():
            if len(tail) > (2 if rows_allowed else 1) or any(not t for t in tail):
                raise ConfigError(f"{option} {text!r} is not {form}: {':'.join(tail)!r} after the store",
                                  f"write {option} {head}:1" + (":0" if rows_allowed else ""))
            return head, tail[0], tail[1] if len(tail) > 1 else None
    raise ConfigError(f"{option} {text!r}: no store at {parts[0]!r} (it does not exist)",
                      f"name an existing store: {form}, e.g. runs.h5:1" + (":0" if rows_allowed else ""))


def stored_rollout(path: str, run: str | None, row: str | None, what: str = "") -> tuple[Any, str, dict]:
    """``(rollout, label, run metadata)``: row ``row`` of ``run``, or the best rollout of the run (or store)."""
    from .store import open_store

    with open_store(path) as store:
        wanted = run_id(store, path, run, what)
        found = rows(store, wanted)
        metadata = {info.run_id: dict(info.metadata) for info in store.runs()}
    if not found:
        raise ConfigError(f"{what}{path!r} holds no rollouts" + (f" in {wanted}" if wanted else ""),
                          "record rollouts first (bp learn --out FILE)")
    if row is not None:
        if not str(row).isdigit() or int(row) >= len(found):
            raise ConfigError(f"{what}row {row!r} is not one of {wanted or 'the store'}'s rows 0-{len(found) - 1}",
                              "give a row number within the run" if wanted else "name a run too (--run)")
        rid, _, rollout = found[int(row)]
        return rollout, f"{path}, {rid} row {row}", metadata[rid]
    rid, best, rollout = best_row(found)
    return rollout, f"{path}, {rid} row {best}, the best throw {'of ' + wanted if wanted else 'stored'} " \
                    f"(reward {rollout.reward:.4f})", metadata[rid]


def best_throw(path: str, run: str | None = None, cup: float | None = None, successes: bool = False) -> dict[str, Any]:
    """The best stored throw (of ``run``, at ``cup``, only safe successes) as the record ``bp store best``
    prints and ``bp throw --params`` takes: parameters, cup, reward, success, d2, and where it is stored."""
    from .store import open_store

    with open_store(path) as store:
        wanted = run_id(store, path, run)
        found = rows(store, wanted)
        numbered = {int(i.run_id.rsplit("-", 1)[-1]): i.run_id for i in store.runs()
                    if i.run_id.rsplit("-", 1)[-1].isdigit()}
        at_cup = None
        if cup is not None:  # the store's own cup filter decides what is at the cup
            there = store.arrays(run=wanted, cup=cup)
            at_cup = {(numbered.get(int(n)), int(k)) for n, k in zip(there["run"], there["index"], strict=True)}
    chosen = [(rid, k, r) for rid, k, r in found
              if (at_cup is None or (rid, k) in at_cup) and (not successes or (r.success and r.safe))]
    if not chosen:
        what = " safe successes" if successes else " rollouts"
        raise ConfigError(f"{path!r} holds no{what}" + (f" at the cup {cup:g} m" if cup is not None else "")
                          + (f" in {run}" if run else ""), "drop a filter, or record rollouts first")
    rid, row, r = best_row(chosen)
    return {"parameters": [float(x) for x in r.parameters], "cup": float(r.cup_position[1]), "reward": float(r.reward),
            "success": bool(r.success and r.safe), "d2": float(r.d2), "store": str(path), "run": rid, "row": row}


def run_state(info: Any) -> str:
    """A stored run's state in words: closed, ended by an error, or not closed (killed or still running)."""
    if info.closed:
        return "closed"
    if info.error:
        return f"ended by an error ({info.error})"
    return "not closed (killed or still running)"


def simulator_of_run(metadata: dict) -> tuple[Any, str | None]:
    """``(simulator, warning)``: the simulator a stored run was recorded with, rebuilt from its stored
    configuration; ``warning`` says when the rebuilt one's configuration hash is not the run's (None if it is)."""
    from .executors import SimulatorSpec
    from .store import config_hash

    spec = SimulatorSpec.of_run(metadata)
    try:
        sim = spec.build()
    except BeerpongError as exc:
        raise ConfigError(f"simulator {spec.name!r} cannot be rebuilt from the run's stored configuration: "
                          f"{exc.problem}",
                          "install the simulator version the run was recorded with (bp store info names it)") from None
    stored = metadata.get("simulator_config_hash")
    now = config_hash(sim.config())
    warning = None if not stored or now == stored else (
        f"simulator {spec.name!r} rebuilt from the stored configuration hashes {now}, the run {stored}: "
        "this version of it differs")
    return sim, warning
