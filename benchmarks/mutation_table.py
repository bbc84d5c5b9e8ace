"""Mutants killed per module, from a finished (or partial) ``mutmut run``: a Markdown table.

Run from the folder that holds ``mutants/`` (see README "Tests that catch bugs"):

    python benchmarks/mutation_table.py [MUTANTS_DIR]

mutmut records one exit code per mutant in ``mutants/<module>.py.meta``: 0 means the tests still
passed (the mutant survived), None that it was not run yet, 33/34 that no test covers it, any other
code that a test failed (killed; a timeout counts as killed too).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

SURVIVED, NO_TESTS = 0, (33, 34)


def tally(meta: Path) -> tuple[int, int, int, int]:
    """(killed, survived, not covered, not run) for one module's meta file."""
    codes = json.loads(meta.read_text()).get("exit_code_by_key", {}).values()
    killed = sum(1 for c in codes if c is not None and c != SURVIVED and c not in NO_TESTS)
    survived = sum(1 for c in codes if c == SURVIVED)
    uncovered = sum(1 for c in codes if c in NO_TESTS)
    pending = sum(1 for c in codes if c is None)
    return killed, survived, uncovered, pending


def main(argv: list[str]) -> int:
    root = Path(argv[1] if len(argv) > 1 else "mutants")
    rows = []
    for meta in sorted(root.rglob("*.py.meta")):
        k, s, u, p = tally(meta)
        if k + s + u + p == 0:
            continue
        tested = k + s + u
        share = f"{100 * k / tested:.1f} %" if tested else "-"
        rows.append((str(meta.relative_to(root))[: -len(".meta")], k, s, u, p, share))
    print("| module | killed | survived | no test | not run | killed / run |")
    print("|---|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| `{r[0]}` | {r[1]} | {r[2]} | {r[3]} | {r[4]} | {r[5]} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
