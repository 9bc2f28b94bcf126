"""The claim registry is checked when it is imported: a misspelt or misshapen entry fails here, not in a run."""

from __future__ import annotations

import pytest

from clhf_exact.claims import CLAIMS, report
from clhf_exact.claims.base import ClaimModule, RegisteredClaim, check_registry

GOOD = ("Theorem 2", "the gradient identity", "clhf_exact.claims.theorem_2")


def test_the_registry_is_checked_on_import_and_every_row_resolves():
    assert report.CLAIMS is CLAIMS and all(isinstance(entry, RegisteredClaim) for entry in CLAIMS)
    assert check_registry(CLAIMS) == CLAIMS
    for entry in CLAIMS:
        assert entry.checked and callable(entry.check())
    assert check_registry([GOOD]) == (RegisteredClaim(*GOOD),)


@pytest.mark.parametrize(
    ("target", "message"),
    [
        (
            "clhf_exact.claims.theorem_two",
            r"CLAIMS\[0\] \(Theorem 2\): expected an importable module, got "
            r"'clhf_exact.claims.theorem_two'",
        ),
        ("clhf_exact.claims.theorem_2:rn", r"expected a function 'rn' in clhf_exact.claims.theorem_2, got None"),
        ("clhf_exact.claims.theorem_2:decide", r"expected clhf_exact.claims.theorem_2:decide to return a ClaimResult"),
        (
            "clhf_exact.claims.theorem_2:check_identity",
            r"expected clhf_exact.claims.theorem_2:check_identity to return a "
            r"ClaimResult",
        ),
        (
            "clhf_exact.claims.theorem_2:CLAIM",
            r"expected a function 'CLAIM' in clhf_exact.claims.theorem_2, got 'Theorem 2'",
        ),
        (
            "clhf_exact.claims.base",
            r"expected clhf_exact.claims.base to define CLAIM, STATEMENT and run, it lacks "
            r"\['CLAIM', 'STATEMENT', 'run'\]",
        ),
        ("clhf_exact.claims.theorem_1", r"expected clhf_exact.claims.theorem_1.CLAIM == 'Theorem 2', got 'Theorem 1'"),
        ("clhf_exact.claim.theorem_2", r"expected a target in clhf_exact.claims.\* or a reason for not checking"),
        (
            "clhf_exact.claims.experiments:paired_f1",
            r"to take the config alone, got the signature \(content: .Mapping\[str, Any\]., env_id",
        ),
    ],
)
def test_a_misspelt_or_misshapen_entry_fails(target, message):
    with pytest.raises(ValueError, match=message):
        check_registry([(GOOD[0], GOOD[1], target)])


def test_a_registry_row_must_be_three_strings_each_name_once():
    with pytest.raises(ValueError, match=r"CLAIMS\[1\]: expected each claim once, got 'Theorem 2' twice"):
        check_registry([GOOD, GOOD])
    with pytest.raises(
        ValueError, match=r"CLAIMS\[0\]: expected \(claim, statement, target\), three non-empty strings"
    ):
        check_registry([("Theorem 2", "", "clhf_exact.claims.theorem_2")])
    with pytest.raises(ValueError, match=r"CLAIMS\[0\]: expected \(claim, statement, target\)"):
        check_registry([("Theorem 2", "statement")])


def test_a_claim_without_a_check_is_registered_with_its_reason_and_reported_as_not_checked(monkeypatch):
    entry = RegisteredClaim("Lemma 9", "a lemma", "needs an oracle nobody has")
    assert check_registry([entry]) == (entry,) and not entry.checked
    monkeypatch.setattr(report, "CLAIMS", (entry,))
    result = report.run_claim("Lemma 9", report.CheckConfig())
    assert result.verdict == "not-checked" and "needs an oracle nobody has" in result.evidence


def test_every_claim_module_follows_the_pattern():
    modules = {entry.target for entry in CLAIMS if ":" not in entry.target}
    assert modules and all(isinstance(__import__(name, fromlist=["run"]), ClaimModule) for name in modules)
