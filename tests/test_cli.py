"""The absim command line: every subcommand has --help; errors are one line."""

import subprocess

import pytest

from tools.cli import build_parser


def test_top_level_help(absim):
    res = subprocess.run([absim, "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "COMMAND" in res.stdout


@pytest.mark.parametrize("command", sorted(build_parser()._subparsers._group_actions[0].choices))
def test_each_subcommand_has_help(command, absim):
    res = subprocess.run([absim, command, "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.startswith("usage: absim " + command)


def test_the_subcommands():
    assert set(build_parser()._subparsers._group_actions[0].choices) == {"run", "sim", "ecu", "replay", "view", "paper", "slip-table", "keygen"}


def test_debug_shows_the_traceback(tmp_path, absim):
    res = subprocess.run([absim, "--debug", "paper", "--out", str(tmp_path), "--theta", "x"], capture_output=True, text=True)
    assert res.returncode == 1 and "Traceback" in res.stderr and res.stderr.rstrip().endswith("e.g. 2.25:4")
