"""Every usage error of `lsf` is one line naming the problem and the fix, exit code 2: Click's own
(a missing argument, a bad value, an unknown command or option) included (issue 12 item 6)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from lsf_cli.main import cli


def _one_error_line(output: str) -> str:
    lines = [ln for ln in output.splitlines() if ln.strip()]
    assert len(lines) == 1, output
    assert lines[0].startswith("Error: "), output
    assert "Usage:" not in output and "Traceback" not in output
    return lines[0]


@pytest.mark.parametrize("args, problem, usage", [
    (["show", "DIR"], "Invalid value for 'F.h5'", "lsf show [OPTIONS] F.h5"),
    (["show"], "Missing argument 'F.h5'", "lsf show [OPTIONS] F.h5"),
    (["plot", "RUN", "--out", "FILE"], "Invalid value for '--out'", "lsf plot [OPTIONS] RUN.h5"),
    (["bogus"], "No such command 'bogus'", "lsf [OPTIONS] COMMAND"),
    (["--bogus"], "No such option '--bogus'", "lsf [OPTIONS] COMMAND"),
    (["robot", "bogus"], "No such command 'bogus'", "lsf robot [OPTIONS] COMMAND"),
    (["bench", "learn"], "Missing argument", "lsf bench learn [OPTIONS]"),
    (["run", "crawl", "--seed", "x"], "'x' is not a valid integer", "lsf run [OPTIONS] TASK"),
    (["reproduce", "--jobs", "x"], "'x' is not a valid integer", "lsf reproduce [OPTIONS]"),
    (["plot"], "Missing argument 'RUN.h5...'", "lsf plot [OPTIONS] RUN.h5..."),
])
def test_click_usage_errors_are_one_line(args: list[str], problem: str, usage: str,
                                         tmp_path: Path) -> None:
    (tmp_path / "DIR").mkdir()
    (tmp_path / "FILE").write_text("a file\n")
    args = [str(tmp_path / a) if a in ("DIR", "FILE", "RUN") else a for a in args]
    res = CliRunner().invoke(cli, args, prog_name="lsf")
    assert res.exit_code == 2, res.output
    line = _one_error_line(res.output)
    assert problem in line and f"usage: {usage}" in line
    assert "--help)" in line  # the fix: the command's usage and where its help is


def test_dof_error_lists_only_the_configurations_scratch_accepts(tmp_path: Path) -> None:
    res = CliRunner().invoke(cli, ["run", "crawl", "--ls", "scratch", "--dof", "2",
                                   "--out", str(tmp_path / "r.h5")])
    assert res.exit_code == 2, res.output
    line = _one_error_line(res.output)
    assert line.endswith("use one of: 3, 4, 5, 6, 7"), line
    res = CliRunner().invoke(cli, ["run", "crawl", "--ls", "scratch", "--dof", "16",
                                   "--out", str(tmp_path / "r.h5")])
    assert res.exit_code == 2 and "no default BF set" in _one_error_line(res.output)
    assert not (tmp_path / "r.h5").exists()


def test_the_installed_command_prints_one_line_too() -> None:
    """The real entry point (not CliRunner): `lsf bogus` and `lsf show` with no file."""
    for args in (["bogus"], ["show"]):
        res = subprocess.run([sys.executable, "-m", "lsf_cli.main", *args],
                             capture_output=True, text=True, timeout=60)
        assert res.returncode == 2, res
        assert res.stdout == ""
        _one_error_line(res.stderr)


def test_a_group_without_its_command_still_shows_its_help() -> None:
    res = CliRunner().invoke(cli, ["robot"], prog_name="lsf")
    assert "Usage: lsf robot" in res.output and "info" in res.output
    assert "Error" not in res.output


def test_run_help_and_the_usage_doc_give_the_same_default_output_name() -> None:
    res = CliRunner().invoke(cli, ["run", "--help"], prog_name="lsf")
    help_text = " ".join(res.output.split())
    readme = " ".join((Path(__file__).parents[1] / "docs/usage.md").read_text().split())
    for name in ("runs/TASK-fusion-sSEED.h5", "runs/TASK-scratch-DOFdof-sSEED.h5"):
        assert name in help_text.replace("- ", "-") and f"`{name}`" in readme
