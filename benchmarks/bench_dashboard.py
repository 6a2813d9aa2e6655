"""``bp dashboard``: how long a stored rollout takes to appear in the page, and how long a big store takes to read.

    python benchmarks/bench_dashboard.py live --rollouts 40          # a live bp learn watched in headless Chromium
    python benchmarks/bench_dashboard.py read STORE [STORE ...]       # the dashboard's read of each store
    python benchmarks/bench_dashboard.py open STORE                   # the page opened on STORE in Chromium

``live``: starts ``bp dashboard`` on an empty directory (the page polls every second, as by default) and
``bp learn --plugin osp`` writing into it; this process reads the store itself every 20 ms and the page every
50 ms, and prints, per change of the stored count, the delay from this process seeing it stored to the page
showing it (median, p90, max).  ``read``: ``read_store`` (the runs table and the comparison's columns) and
``run_detail`` of the first run, median of 3.  ``open``: a new ``bp dashboard STORE`` and a page loaded, from
the page's request to the runs table shown, and to its first run's learning curve and the comparison drawn
(median of 3 servers).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def live(rollouts: int, poll_ms: int) -> dict:
    from playwright.sync_api import sync_playwright

    from beerpong_core.store import open_store

    work = Path(tempfile.mkdtemp(prefix="bp-dash-"))
    store = work / "live.h5"
    dash = subprocess.Popen(["bp", "dashboard", str(work), "--port", "0", "--poll", str(poll_ms)],
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    assert dash.stderr is not None
    url = re.search(r"(http://\S+/)", dash.stderr.readline()).group(1)  # type: ignore[union-attr]
    stored: dict[int, float] = {}  # count -> when this process first read it from the store
    shown: dict[int, float] = {}  # count -> when the page first showed it
    done = threading.Event()

    def watch_store() -> None:
        while not done.is_set():
            try:
                with open_store(store, wait=0.5) as s:
                    n = sum(r.n_rollouts for r in s.runs())
                stored.setdefault(n, time.monotonic())
            except Exception:  # noqa: BLE001  (not created yet, or being created: look again)
                pass
            time.sleep(0.02)

    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=shutil.which("chromium"), args=["--no-sandbox"])
            page = browser.new_page()
            page.goto(url)
            watcher = threading.Thread(target=watch_store, daemon=True)
            watcher.start()
            learner = subprocess.Popen(["bp", "learn", "--plugin", "osp", "--rollouts", str(rollouts), "--quiet",
                                        "--out", str(store)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            while True:
                n = int(page.evaluate("document.getElementById('runs').dataset.rollouts || '0'"))
                now = time.monotonic()
                for k in range(1, n + 1):
                    shown.setdefault(k, now)
                if n >= rollouts:
                    break
                time.sleep(0.05)
            learner.wait()
            done.set()
            browser.close()
    finally:
        dash.send_signal(signal.SIGINT)
        dash.wait(timeout=30)
    delays = [shown[n] - t for n, t in stored.items() if n > 0 and n in shown]
    return {"rollouts": rollouts, "poll_ms": poll_ms, "changes": len(delays),
            "delay_median_s": float(np.median(delays)), "delay_p90_s": float(np.percentile(delays, 90)),
            "delay_max_s": float(np.max(delays))}


def open_page(path: str) -> dict:
    from playwright.sync_api import sync_playwright

    times, tables = [], []
    for _ in range(3):
        dash = subprocess.Popen(["bp", "dashboard", path, "--port", "0"], stderr=subprocess.PIPE, text=True,
                                start_new_session=True)
        assert dash.stderr is not None
        url = re.search(r"(http://\S+/)", dash.stderr.readline()).group(1)  # type: ignore[union-attr]
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=shutil.which("chromium"), args=["--no-sandbox"])
                page = browser.new_page()
                t0 = time.monotonic()
                page.goto(url)
                page.wait_for_function("document.getElementById('runs').dataset.rollouts !== undefined",
                                       timeout=60_000)
                tables.append(time.monotonic() - t0)
                page.wait_for_function("document.getElementById('curve').dataset.points !== undefined && "
                                       "document.getElementById('compare').dataset.groups !== undefined",
                                       timeout=60_000)
                times.append(time.monotonic() - t0)
                browser.close()
        finally:
            dash.send_signal(signal.SIGINT)
            dash.wait(timeout=30)
    return {"store": path, "runs_table_s": float(np.median(tables)), "page_ready_s": float(np.median(times)),
            "all_s": [round(t, 3) for t in times]}


def read(paths: list[str]) -> list[dict]:
    from beerpong_core.dashboard.data import read_store, run_detail

    out = []
    for path in map(Path, paths):
        times, detail_times = [], []
        for _ in range(3):
            t0 = time.perf_counter()
            data = read_store(path)
            times.append(time.perf_counter() - t0)
            if data.runs:
                t0 = time.perf_counter()
                run_detail(path, data.runs[0]["run"])
                detail_times.append(time.perf_counter() - t0)
        out.append({"store": str(path), "runs": len(data.runs), "rollouts": sum(r["rollouts"] for r in data.runs),
                    "read_store_s": float(np.median(times)),
                    "run_detail_s": float(np.median(detail_times)) if detail_times else None})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="what", required=True)
    p_live = sub.add_parser("live")
    p_live.add_argument("--rollouts", type=int, default=40)
    p_live.add_argument("--poll", type=int, default=1000, help="the page's poll interval (ms)")
    p_read = sub.add_parser("read")
    p_read.add_argument("stores", nargs="+")
    p_open = sub.add_parser("open")
    p_open.add_argument("store")
    args = parser.parse_args()
    if args.what == "live":
        result: object = live(args.rollouts, args.poll)
    elif args.what == "read":
        result = read(args.stores)
    else:
        result = open_page(args.store)
    json.dump(result, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
