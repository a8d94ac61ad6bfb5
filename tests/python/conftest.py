"""Shared pytest settings of the interop tests.

scripts/test.sh installs every package these tests need and sets EXCAVLOG_STRICT=1: then a
test that would skip (a missing package, chromium, the rerun CLI) fails instead, so a
missing install step cannot pass CI silently. Run by hand without it, they skip.
"""

import os

import pytest

STRICT = os.environ.get("EXCAVLOG_STRICT") == "1"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if STRICT and report.skipped:
        report.outcome = "failed"
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr
        report.longrepr = f"skipped under EXCAVLOG_STRICT=1 (scripts/test.sh installs everything): {reason}"


def pytest_collectreport(report):
    if STRICT and report.skipped:
        report.outcome = "failed"
