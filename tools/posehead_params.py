#!/usr/bin/env python3
"""Print the pose head's parameter count by component, for DiffWAM and DiffWAM-Flash at full size.

Usage: PYTHONPATH=python python tools/posehead_params.py [--markdown]
(the paper reports about 72M pose-head parameters at the native 15x26 grid).
"""

from __future__ import annotations

import argparse

from diffwam_exec.posehead.config import PoseHeadConfig
from diffwam_exec.posehead.config import BLOCKS
from diffwam_exec.posehead.model import PoseHead, parameter_count_by_component


def count_table(configs: dict[str, PoseHeadConfig]) -> dict[str, dict[str, dict[str, int]]]:
    """{variant: {component: {"total", "trainable"}}} (each model built once, on the CPU)."""
    return {name: parameter_count_by_component(PoseHead(config)) for name, config in configs.items()}


def format_table(table: dict[str, dict[str, dict[str, int]]], markdown: bool = False) -> str:
    variants = list(table)
    header = ["component"] + [f"{v} total" for v in variants] + [f"{v} trainable" for v in variants]
    rows = [
        [name] + [f"{table[v][name]['total']:,}" for v in variants] + [f"{table[v][name]['trainable']:,}" for v in variants]
        for name in BLOCKS
    ]
    rows.append(
        ["all"]
        + [f"{sum(c['total'] for c in table[v].values()):,}" for v in variants]
        + [f"{sum(c['trainable'] for c in table[v].values()):,}" for v in variants]
    )
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(row) + " |" for row in rows]
        return "\n".join(lines)
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    return "\n".join("  ".join(cell.rjust(w) if i else cell.ljust(w) for i, (cell, w) in enumerate(zip(r, widths))) for r in [header, *rows])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--markdown", action="store_true", help="print a Markdown table")
    args = parser.parse_args()
    table = count_table({"DiffWAM": PoseHeadConfig.diffwam(), "DiffWAM-Flash": PoseHeadConfig.flash()})
    print(format_table(table, markdown=args.markdown))


if __name__ == "__main__":
    main()
