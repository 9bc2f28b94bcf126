"""Every bad command-line argument ends the command in seconds, before any work.

``check --seed -1`` used to run and end with 8 of 10 claims "inconclusive"; ``--out`` at a file or a read-only
folder failed with a traceback after 35 s of work. Now each is argparse's usage error: exit code 2, a message
naming the option, no traceback, and nothing left on disk.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from clhf_exact import cli

pytestmark = pytest.mark.integration


@pytest.fixture(autouse=True)
def no_work(monkeypatch):
    """A bad argument must stop the command before any work: the work functions fail the test if reached."""
    import clhf_exact.claims
    import clhf_exact.experiments.plan

    def work_started(*args, **kwargs):
        raise AssertionError("the command started working before rejecting its arguments")

    monkeypatch.setattr(clhf_exact.claims, "run_all", work_started)
    monkeypatch.setattr(clhf_exact.experiments.plan, "run_experiment", work_started)


def _fails(arguments: list[str], message: str, capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(arguments)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2, err
    assert message in err, err
    assert "Traceback" not in err
    return err


@pytest.fixture
def a_file(tmp_path) -> Path:
    path = tmp_path / "a-file.txt"
    path.write_text("not a folder")
    return path


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["check", "--seed", "-1"], "argument --seed: expected an integer >= 0, got -1"),
        (["check", "--seed", "1.5"], "argument --seed: expected an integer >= 0, got '1.5'"),
        (["check", "--seed", "zero"], "argument --seed: expected an integer >= 0, got 'zero'"),
        (["frozenlake", "--seeds", "0"], "argument --seeds: expected an integer >= 1, got 0"),
        (["frozenlake", "--seeds", "-3"], "argument --seeds: expected an integer >= 1, got -3"),
        (["frozenlake", "--steps", "abc"], "argument --steps: expected comma-separated integers, got 'abc'"),
        (["frozenlake", "--steps", "100,"], "argument --steps: expected comma-separated integers, got '100,'"),
        (
            ["frozenlake", "--steps", "100,-200"],
            "argument --steps: expected comma-separated integers >= 1, got '100,-200'",
        ),
        (["frozenlake", "--steps", "0"], "argument --steps: expected comma-separated integers >= 1, got '0'"),
        (["frozenlake", "--methods", "icrl,,ccpg-tc"], "argument --methods: expected comma-separated names"),
        (["frozenlake", "--methods", "icrl,bogus"], "methods: expected one of"),
        (["frozenlake", "--denominator", "0"], "argument --denominator: expected an integer >= 1, got 0"),
        (["frozenlake", "--iterations", "-1"], "argument --iterations: expected an integer >= 1, got -1"),
        (["frozenlake", "--n-jobs", "0"], "argument --n-jobs: expected a non-zero integer (-1 = all cores), got 0"),
        (["frozenlake", "--n-jobs", "two"], "argument --n-jobs: expected an integer, got 'two'"),
        (["safety-gym", "ccpg", "--n-jobs", "0"], "argument --n-jobs: expected a non-zero integer"),
        (["safety-gym", "run", "--seeds", "0"], "seeds: expected an integer >= 1, got 0"),
    ],
)
def test_bad_numbers_and_lists(arguments, message, capsys, tmp_path):
    _fails([*arguments, "--out", str(tmp_path / "out")], message, capsys)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("command", "option"),
    [
        (["check"], "--out"),
        (["frozenlake"], "--out"),
        (["safety-gym", "run"], "--out"),
        (["safety-gym", "run"], "--data-dir"),
        (["safety-gym", "ccpg"], "--out"),
        (["safety-gym", "ccpg"], "--data-dir"),
    ],
)
def test_output_folder_that_is_a_file(command, option, a_file, capsys):
    _fails(
        [*command, option, str(a_file)],
        f"argument {option}: expected a folder, got '{a_file}', which is an existing file",
        capsys,
    )
    _fails(
        [*command, option, str(a_file / "below")],
        f"argument {option}: expected a folder that can be created and written, got '{a_file / 'below'}'",
        capsys,
    )
    assert a_file.read_text() == "not a folder"


def test_output_folder_on_a_read_only_filesystem(capsys):
    # /proc refuses new entries even to root, where permission bits would not.
    if not Path("/proc/self").is_dir():
        pytest.skip("no /proc")
    _fails(
        ["check", "--out", "/proc/clhf-exact-report"],
        "argument --out: expected a folder that can be created and written, got '/proc/clhf-exact-report'",
        capsys,
    )


def test_output_folder_without_write_permission(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):
            pytest.skip("running as root: permission bits do not stop writes (the /proc test covers this case)")
        _fails(
            ["check", "--out", str(locked)], "argument --out: expected a folder that can be created and written", capsys
        )
        _fails(["check", "--out", str(locked / "new")], "argument --out: expected a folder that can be created", capsys)
    finally:
        locked.chmod(0o700)


def test_good_arguments_parse_and_leave_nothing_behind(tmp_path):
    target = tmp_path / "new" / "deeper"
    args = cli.build_parser().parse_args(["check", "--seed", "3", "--out", str(target)])
    assert (args.seed, args.out) == (3, str(target))
    # The probe created the folders and a file, and removed them again.
    assert list(tmp_path.iterdir()) == []
    existing = tmp_path / "existing"
    existing.mkdir()
    args = cli.build_parser().parse_args(
        [
            "frozenlake",
            "--out",
            str(existing),
            "--steps",
            " 100, 200",
            "--seeds",
            "2",
            "--methods",
            "icrl, ccpg-tc",
            "--n-jobs",
            "-1",
        ]
    )
    assert (args.steps, args.seeds, args.methods, args.n_jobs) == ((100, 200), 2, ("icrl", "ccpg-tc"), -1)
    assert list(existing.iterdir()) == []
    args = cli.build_parser().parse_args(["safety-gym", "ccpg", "--out", str(existing), "--data-dir", str(target)])
    assert (args.out, args.data_dir) == (str(existing), str(target)) and not target.exists()


def test_rejected_by_the_command_after_parsing_leaves_no_folder(tmp_path, capsys):
    # --methods is checked against the experiment's choices by the command itself, after --out was probed.
    _fails(["frozenlake", "--out", str(tmp_path / "new"), "--methods", "bogus"], "methods: expected one of", capsys)
    assert list(tmp_path.iterdir()) == []


def test_check_seed_minus_one_from_the_shell(tmp_path):
    command = [sys.executable, "-m", "clhf_exact.cli", "check", "--seed", "-1", "--out", str(tmp_path / "r")]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert "clhf-exact check: error: argument --seed: expected an integer >= 0, got -1" in done.stderr
    assert "Traceback" not in done.stderr and done.stdout == ""
    # No verdict table and no report folder: nothing ran before the refusal.
    assert not (tmp_path / "r").exists()
