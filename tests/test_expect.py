"""``clhf-exact check --expect RESULTS.json`` pins the verdicts for CI.

It exits 0 iff every verdict equals the one in a previous ``results.json`` and otherwise lists the differences
(claim, expected, got; claims missing or new) and exits 4; the file is checked when the arguments are parsed (exit 2,
before any work). The checks are not run: ``run_all`` is replaced, as in the other CLI tests.
"""

from __future__ import annotations

import json

import pytest

import clhf_exact.claims as claims
from clhf_exact import cli

RESULTS = [
    claims.ClaimResult("Theorem 2", "stated", "confirmed", "ok"),
    claims.ClaimResult("Proposition 4", "stated", "refuted", "computed", numbers={"gap": float("nan")}),
]


@pytest.fixture
def fake_run(monkeypatch):
    """``run_all`` returns :data:`RESULTS` (or what the test sets in the returned list) without computing."""
    results = list(RESULTS)
    monkeypatch.setattr(claims, "run_all", lambda config, progress=True: (results, []))
    return results


def _pinned(tmp_path, fake_run) -> str:
    """A results.json written by a real (faked) `clhf-exact check` run."""
    assert cli.main(["check", "--out", str(tmp_path / "first"), "--no-progress"]) == 0
    return str(tmp_path / "first" / "results.json")


@pytest.mark.parametrize("strict", [False, True])
def test_the_same_verdicts_exit_0_even_with_a_pinned_refuted(strict, tmp_path, fake_run, capsys):
    pinned = _pinned(tmp_path, fake_run)
    argv = ["check", "--out", str(tmp_path / "second"), "--no-progress", "--expect", pinned]
    assert cli.main(argv + (["--strict"] if strict else [])) == 0
    assert "all 2 verdicts as expected" in capsys.readouterr().out
    # Without --expect, --strict fails on the refuted row.
    assert cli.main(["check", "--out", str(tmp_path / "third"), "--no-progress", "--strict"]) == cli.STRICT_EXIT_CODE


def test_a_changed_missing_or_new_claim_is_listed_and_exits_4(tmp_path, fake_run, capsys):
    pinned = _pinned(tmp_path, fake_run)
    capsys.readouterr()
    fake_run[1] = claims.ClaimResult("Proposition 4", "stated", "confirmed", "computed")
    fake_run.append(claims.ClaimResult("Assumption 2", "stated", "inconclusive", "new row"))
    del fake_run[0]
    argv = ["check", "--out", str(tmp_path / "second"), "--no-progress", "--strict", "--expect", pinned]
    assert cli.main(argv) == cli.EXPECT_EXIT_CODE == 4
    err = capsys.readouterr().err
    assert "3 difference(s)" in err
    assert "Proposition 4: expected refuted, got confirmed" in err
    assert "Theorem 2: expected confirmed, missing from this run" in err
    assert "Assumption 2: new in this run (got inconclusive), not in the expected results" in err


def test_verdict_differences_is_empty_only_for_equal_verdicts():
    assert cli.verdict_differences({"Theorem 2": "confirmed", "Proposition 4": "refuted"}, RESULTS) == []
    assert cli.verdict_differences({"Theorem 2": "confirmed", "Proposition 4": "inconclusive"}, RESULTS) == [
        "Proposition 4: expected inconclusive, got refuted"
    ]


def _rejected(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2, err
    assert "argument --expect" in err and message in err, err
    assert "Traceback" not in err


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "which does not exist"),
        ("{not json", "expected a strict JSON results.json"),
        (
            '{"claims": [{"claim": "Theorem 2", "verdict": "confirmed", "numbers": {"x": NaN}}]}',
            "NaN is not strict JSON",
        ),
        (
            '{"claims": [{"claim": "Theorem 2", "verdict": "confirmed", "numbers": {"x": Infinity}}]}',
            "Infinity is not strict JSON",
        ),
        ('{"verdicts": []}', "with a 'claims' list"),
        ("[1, 2]", "with a 'claims' list"),
        ('{"claims": [{"claim": "Theorem 2", "verdict": "fine"}]}', "expected claims[0]"),
        (
            '{"claims": [{"claim": "Theorem 2", "verdict": "confirmed"}, {"claim": "Theorem 2", "verdict": "refuted"}]}',
            "expected claims[1]",
        ),
        ('{"claims": ["Theorem 2"]}', "expected claims[0]"),
    ],
)
def test_a_bad_expect_file_is_a_usage_error_before_any_work(content, message, tmp_path, monkeypatch, capsys):
    def work_started(*args, **kwargs):
        raise AssertionError("the command started working before rejecting --expect")

    monkeypatch.setattr(claims, "run_all", work_started)
    path = tmp_path / "results.json"
    if content is not None:
        path.write_text(content)
    _rejected(["check", "--out", str(tmp_path / "out"), "--expect", str(path)], message, capsys)


def test_a_folder_is_not_an_expect_file(tmp_path, capsys):
    _rejected(["check", "--out", str(tmp_path / "out"), "--expect", str(tmp_path)], "which is a folder", capsys)


def test_the_written_results_parse_strictly_and_the_exit_codes_are_documented(tmp_path, fake_run):
    pinned = _pinned(tmp_path, fake_run)
    content = json.loads(open(pinned).read(), parse_constant=lambda constant: pytest.fail(f"bare {constant}"))
    assert content["claims"][1]["numbers"]["gap"] is None
    assert cli.expected_results(pinned) == {"Theorem 2": "confirmed", "Proposition 4": "refuted"}
    help_text = cli.build_parser()._subparsers._group_actions[0].choices["check"].format_help()
    assert "--expect RESULTS.json" in help_text and f"{cli.EXPECT_EXIT_CODE} with --expect" in " ".join(
        help_text.split()
    )
