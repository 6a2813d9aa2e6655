"""The README's two quickstart commands and .ci/run stay in step."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    return re.findall(r"```bash\n(.+?)\n```", text, flags=re.S)[:2]


def test_readme_starts_with_an_install_and_run_command_and_a_test_command():
    main, tests = readme_commands()
    assert "pip install" in main and "bp learn --plugin osp" in main
    assert "pip install" in tests and "pytest" in tests
    for cmd in (main, tests):
        for dist in (".", "plugins/sim_drake", "plugins/learners"):
            assert re.search(rf"-e '?{re.escape(dist)}(\[test\])?'?(\s|$)", cmd), (dist, cmd)


def test_ci_installs_and_tests_as_the_readme_says():
    _, tests = readme_commands()
    ci = (ROOT / ".ci" / "run").read_text()
    install = re.search(r"pip install (.+?) &&", tests).group(1)
    assert f"pip install --quiet {install}" in ci.replace("python -m ", ""), (install, ci)
    pytest_args = tests.split("pytest", 1)[1].strip()
    assert f"pytest {pytest_args}" in ci


def test_every_hook_is_documented():
    from beerpong_core import hookspecs

    doc = (ROOT / "docs" / "plugins.md").read_text()
    for name in dir(hookspecs):
        if name.startswith("bp_"):
            assert len(getattr(hookspecs, name).__doc__ or "") > 200, name
            assert f"`{name}(" in doc, f"{name} is not described in docs/plugins.md"


@pytest.mark.slow
def test_the_python_api_example_runs(tmp_path, monkeypatch):
    """The README's Python API block, executed as written (it learns: OSP on the Drake simulator)."""
    text = (ROOT / "README.md").read_text()
    (code,) = [c for c in re.findall(r"```python\n(.+?)\n```", text, flags=re.S) if "Experiment" in c]
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    result, learner = scope["result"], scope["learner"]
    assert len(result.rollouts) == 30 and (tmp_path / "bp-runs" / "api.h5").is_file()
    assert result.best_params.shape == (15,) and 0.0 <= result.best_reward <= 1.0
    assert learner.n_updates_ == 20 and len(learner.history_) == 200


def test_the_gymnasium_example_runs(capsys):
    """The README's gymnasium block, executed as written (five one-step episodes on the Drake simulator)."""
    pytest.importorskip("gymnasium")
    pytest.importorskip("pydrake")
    text = (ROOT / "README.md").read_text()
    (code,) = [c for c in re.findall(r"```python\n(.+?)\n```", text, flags=re.S) if "gymnasium" in c]
    exec(compile(code, "README.md", "exec"), {})
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 5 and all(line.startswith("cup ") and "reward" in line for line in lines)


def test_every_bp_command_the_readme_shows_exists():
    """Each ``bp ...`` line of the README's shell blocks names a command and options that command takes."""
    from click.testing import CliRunner

    from beerpong_core.cli import cli

    text = (ROOT / "README.md").read_text()
    lines = [line.split("#")[0].strip() for block in re.findall(r"```bash\n(.+?)\n```", text, flags=re.S)
             for line in block.splitlines()]
    commands = [part.strip() for line in lines for part in line.split("&&") if part.strip().startswith("bp ")]
    assert len(commands) > 20
    for command in commands:
        words = command.replace(">", " > ").split(">")[0].split()[1:]
        group = [w for w in words[:2] if not w.startswith("-")]
        if group[:1] in (["store"], ["gp"], ["bench"], ["plugins"]):
            group = group[:2]
        else:
            group = group[:1]
        result = CliRunner().invoke(cli, [*group, "--help"])
        assert result.exit_code == 0, (command, result.output)
        for option in (w.split("=")[0] for w in words if w.startswith("--")):
            assert option in result.output, (command, option)


def _results() -> str:
    return (ROOT / "docs" / "results.md").read_text()


def test_the_readme_s_sample_output_is_the_results_page_s():
    """The main job's output the README shows is the one measured on the results page, line for line (a line
    the README cuts short with '...' begins as the measured one)."""
    text = (ROOT / "README.md").read_text()
    (sample,) = [b for b in re.findall(r"```text\n(.+?)\n```", text, flags=re.S) if "rollouts," in b]
    (measured,) = [b for b in re.findall(r"```text\n(.+?)\n```", _results(), flags=re.S) if "rollouts," in b]
    measured_lines = measured.splitlines()
    for line in sample.splitlines():
        head = line.split("...")[0] if "..." in line else line
        assert any(m.startswith(head) for m in measured_lines), line


def test_every_example_the_readme_shows_is_timed_on_the_results_page():
    """The README gives no durations of its own: each example command's time is in the results page's table."""
    text = (ROOT / "README.md").read_text()
    block = re.findall(r"```bash\n(.+?)\n```", text, flags=re.S)[2]
    table = _results()[_results().index("## The README's examples"):_results().index("## The test suite")]
    for line in block.splitlines():
        command = line.split("  #")[0].strip()
        assert f"| `{command}` |" in table, command


def test_the_readme_quotes_no_measured_figure_of_its_own():
    """Every measured figure is in docs/results.md once; the README's prose links there instead of quoting one
    (code blocks, commands and the facts of the task, such as the 15 parameters, aside)."""
    text = (ROOT / "README.md").read_text()
    prose = re.sub(r"```.+?```", "", text, flags=re.S)
    prose = re.sub(r"`[^`]*`", "", prose)
    figures = re.findall(r"\b\d+(?:\.\d+)?\s?(?:%|ms\b|s\b|min\b|x\b|minutes\b|seconds\b|rollouts\b|of \d+)", prose)
    assert not figures, figures
