"""Unit-test helpers: the frame-consistency agreement table in the terminal summary."""

from __future__ import annotations

import pytest

AGREEMENT_ROWS = pytest.StashKey[list[str]]()


@pytest.fixture
def agreement_report(request: pytest.FixtureRequest) -> list[str]:
    """Rows appended here are printed under "frame consistency" at the end of the run."""
    return request.config.stash.setdefault(AGREEMENT_ROWS, [])


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter, config: pytest.Config) -> None:
    rows = config.stash.get(AGREEMENT_ROWS, [])
    if rows:
        terminalreporter.section("frame consistency (decisions in random frames, mapped back)")
        for row in rows:
            terminalreporter.write_line(row)
