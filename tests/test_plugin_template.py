"""``bp plugins new``: each kind's distribution, built and installed as it is, is listed, passes the kit and runs."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest
from click.testing import CliRunner

from beerpong_core.cli import cli

KINDS = ("learner", "scenario", "simulator")


def test_a_bad_name_an_unknown_kind_and_an_existing_directory_are_one_line_errors(tmp_path):
    runner = CliRunner()
    for args, fragment in ((["Bad_Name", "--kind", "learner"], "is not a plugin name"),
                           (["-x", "--kind", "learner"], "No such option"),
                           (["ok", "--kind", "robot"], "'robot' is not one of")):
        result = runner.invoke(cli, ["plugins", "new", *args, "--dir", str(tmp_path)])
        assert result.exit_code != 0 and fragment in result.output and "Traceback" not in result.output
    assert runner.invoke(cli, ["plugins", "new", "twice", "--kind", "learner", "--dir", str(tmp_path)]).exit_code == 0
    before = sorted(p.read_text() for p in (tmp_path / "beerpong-twice").rglob("*") if p.is_file())
    again = runner.invoke(cli, ["plugins", "new", "twice", "--kind", "scenario", "--dir", str(tmp_path)])
    assert again.exit_code != 0 and "exists already" in again.output
    assert sorted(p.read_text() for p in (tmp_path / "beerpong-twice").rglob("*") if p.is_file()) == before
    mixed = runner.invoke(cli, ["plugins", "--check", "new", "x", "--kind", "learner", "--dir", str(tmp_path)])
    assert mixed.exit_code != 0 and "belong to bp plugins" in mixed.output


@pytest.mark.slow
@pytest.mark.drake
def test_generated_plugins_install_list_pass_the_kit_and_run(tmp_path, subprocess_env):
    runner = CliRunner()
    for kind in KINDS:
        result = runner.invoke(cli, ["plugins", "new", f"demo-{kind}", "--kind", kind, "--dir", str(tmp_path)])
        assert result.exit_code == 0, result.output
        root = tmp_path / f"beerpong-demo-{kind}"
        for rel in ("pyproject.toml", "README.md", f"beerpong_demo_{kind}/__init__.py",
                    f"beerpong_demo_{kind}/{kind}.py", f"tests/test_demo_{kind}.py", ".github/workflows/test.yml"):
            assert (root / rel).is_file(), rel
    site = tmp_path / "site"
    pip = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                          "--target", str(site), *(str(tmp_path / f"beerpong-demo-{k}") for k in KINDS)],
                         capture_output=True, text=True, timeout=300)
    assert pip.returncode == 0, pip.stderr
    env = {**subprocess_env, "PYTHONPATH": str(site)}

    def bp(*args):
        return subprocess.run([sys.executable, "-m", "beerpong_core", *args], capture_output=True, text=True,
                              timeout=300, env=env, cwd=tmp_path)

    listed = json.loads(bp("plugins", "--json").stdout)
    found = {r["name"]: r for r in listed["plugins"]}
    for kind in KINDS:
        assert found[f"demo-{kind}"]["kind"] == kind and found[f"demo-{kind}"]["error"] is None
        assert found[f"demo-{kind}"]["distribution"] == f"beerpong-demo-{kind}"
    check = bp("plugins", "--check", *(a for k in KINDS for a in ("--only", f"demo-{k}")))
    passed = re.search(r"(\d+) of (\d+) checks passed", check.stderr)
    assert check.returncode == 0 and passed and passed[1] == passed[2], check.stdout + check.stderr
    for args in (["--plugin", "demo-learner", "--rollouts", "16"],  # on the Drake simulator
                 ["--plugin", "fd", "--scenario", "demo-scenario", "--rollouts", "20"],
                 ["--plugin", "demo-learner", "--sim", "demo-simulator", "--rollouts", "16"]):
        out = tmp_path / f"{args[1]}-{len(os.listdir(tmp_path))}.h5"
        run = bp("learn", *args, "--quiet", "--json", "--out", str(out))
        assert run.returncode == 0, run.stderr
        summary = json.loads(run.stdout.strip().splitlines()[-1])
        assert summary["rollouts"] == int(args[-1]) and out.exists()
    tests = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"],
                           capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path / "beerpong-demo-learner")
    assert tests.returncode == 0, tests.stdout[-2000:]
