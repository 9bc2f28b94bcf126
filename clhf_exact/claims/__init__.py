"""The paper's claims, each checked by a computation that decides its verdict (`clhf-exact check`)."""

from clhf_exact.claims.base import VERDICTS, CheckConfig, ClaimResult, Correction
from clhf_exact.claims.report import CLAIMS, format_table, run_all, run_claim, write_report

__all__ = [
    "CLAIMS",
    "VERDICTS",
    "CheckConfig",
    "ClaimResult",
    "Correction",
    "format_table",
    "run_all",
    "run_claim",
    "write_report",
]
