"""The fuzzing run's count: how many inputs were generated, per reader and in all."""

from __future__ import annotations

import sys


def pytest_terminal_summary(terminalreporter) -> None:
    fuzz = sys.modules.get("test_fuzz_readers") or next(
        (m for k, m in sys.modules.items() if k.endswith("test_fuzz_readers")), None
    )
    counts = getattr(fuzz, "GENERATED", None)
    if counts:
        each = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
        terminalreporter.write_line(f"fuzz: {sum(counts.values())} generated inputs ({each})")
