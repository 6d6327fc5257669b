"""Writing one benchmark's section of docs/BENCHMARKS.md, between its start and end markers."""

from __future__ import annotations

from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[2] / "docs" / "BENCHMARKS.md"
HEADER = ("# Benchmarks\n\nMedians of repeated rounds, measured side by side in one run; machines are shared and "
          "noisy (p99 columns especially), so compare ratios within a run.\n")


def markers(name: str) -> tuple[str, str]:
    return f"<!-- {name}:start -->", f"<!-- {name}:end -->"


def write_section(name: str, body: str) -> Path:
    """Replaces (or appends) the section ``name``; ``body`` is the Markdown between the markers."""
    start, end = markers(name)
    section = f"{start}\n{body.strip()}\n{end}"
    text = BENCHMARKS.read_text() if BENCHMARKS.exists() else HEADER
    if start in text:
        head, rest = text.split(start, 1)
        text = head + section + rest.split(end, 1)[1]
    else:
        text = text.rstrip("\n") + "\n\n" + section + "\n"
    BENCHMARKS.write_text(text)
    return BENCHMARKS
