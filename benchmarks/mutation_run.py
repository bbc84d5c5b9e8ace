"""Mutation testing of the core modules, one module at a time against its fast tests (issue 15).

    python benchmarks/mutation_run.py [MODULE ...] [--workdir /tmp/harpnext-mutation]

For each module (default: all of ``MODULES``) this copies the tree (no ``.git``, ``.venv``) into
``WORKDIR/<name>``, writes that copy's ``[tool.mutmut]`` (the module alone, its fast tests), runs
``mutmut run --max-children 1`` with one torch thread (an OpenMP pool does not survive mutmut's
fork) and prints the killed / survived table of all the modules run (``mutation_table.py``).
``mutmut results`` / ``mutmut show NAME`` inside a module's copy list and show its survivors.
Not part of CI: on 2 cores the whole set takes about 40 minutes.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# module -> the pytest selection that mutmut runs for it (fast tests only: the ones that run a
# full-size network are left out)
MODULES: dict[str, list[str]] = {
    "harpnext/model/projection.py": ["tests/harpnext/model/test_projection.py"],
    "harpnext/model/preprocess.py": [
        "tests/harpnext/model/test_preprocess.py",
        "tests/harpnext/model/test_projection.py",
        "tests/harpnext/bench/test_timing.py::test_classical_and_device_preprocessing_agree",
        "tests/harpnext/inference/test_shape_ladder.py::test_ladder_sizes",
    ],
    "harpnext/evaluation/metrics.py": ["tests/harpnext/evaluation/test_metrics.py"],
    "harpnext/inference/weights_file.py": ["tests/harpnext/inference/test_weights_file.py"],
    "harpnext/inference/official_import.py": [
        "tests/harpnext/inference/test_official_import.py",
        "-k",
        "not reproduces and not projection and not ckpt_last and not incomplete",
    ],
    "pipeline/pointcloud/codec.py": ["tests/pipeline/pointcloud/test_codec.py"],
    "pipeline/sinks/": ["tests/pipeline/sinks/"],
    "pipeline/label/": ["tests/pipeline/label/test_label.py", "tests/pipeline/label/test_label_plan.py"],
}


def copy_tree(dst: Path) -> None:
    """The working tree without VCS, virtual environments or earlier mutants."""
    if dst.exists():
        shutil.rmtree(dst)
    ignore = shutil.ignore_patterns(".git", ".venv*", "mutants", "*.egg-info", "__pycache__", ".pytest_cache")
    shutil.copytree(ROOT, dst, ignore=ignore, symlinks=True)
    subprocess.run(["git", "init", "-q"], cwd=dst, check=True)
    link = dst / "harpnext" / "schemas"  # the schemas beside the package, as mutmut's copy sees them
    if not link.exists():
        link.symlink_to("../schemas")


def configure(dst: Path, module: str, selection: list[str]) -> None:
    """Replace the copy's ``[tool.mutmut]`` table with this module and its tests."""
    path = dst / "pyproject.toml"
    text = path.read_text()
    start = text.index("[tool.mutmut]")
    end = text.find("\n[", start + 1)
    end = len(text) if end < 0 else end
    block = (
        "[tool.mutmut]\n"
        f"paths_to_mutate = {json.dumps([module])}\n"
        f"pytest_add_cli_args_test_selection = {json.dumps(selection)}\n"
        'also_copy = ["schemas", "tests", "harpnext", "pipeline"]\n'
        "timeout_multiplier = 5.0\n"  # a loaded machine must not turn slow kills into timeouts
    )
    path.write_text(text[:start] + block + text[end:])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("modules", nargs="*", default=list(MODULES), help="default: every core module")
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/harpnext-mutation"))
    args = ap.parse_args(argv)
    unknown = [m for m in args.modules if m not in MODULES]
    if unknown:
        ap.error(f"unknown module(s) {unknown}; choose from {list(MODULES)}")
    env = {**os.environ, "HARPNEXT_TEST_THREADS": "1", "OMP_NUM_THREADS": "1"}
    env.setdefault("HARPNEXT_SHARED", str(ROOT.parent / "shared"))
    mutmut = Path(sys.executable).with_name("mutmut")
    tables = []
    for module in args.modules:
        dst = args.workdir / module.strip("/").replace("/", "_").removesuffix(".py")
        copy_tree(dst)
        configure(dst, module, MODULES[module])
        t0 = time.perf_counter()
        with open(dst / "mutmut.log", "w") as log:  # the progress spinner is long: keep it out of sight
            subprocess.run(
                [str(mutmut), "run", "--max-children", "1"], cwd=dst, env=env, stdout=log, stderr=log
            )
        print(f"{module}: {time.perf_counter() - t0:.0f} s ({dst})", file=sys.stderr, flush=True)
        tables.append(dst / "mutants")
    rows = []
    for mutants in tables:
        out = subprocess.run(
            [sys.executable, str(ROOT / "benchmarks" / "mutation_table.py"), str(mutants)],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.splitlines()
        rows.extend(out[2:])
    print("| module | killed | survived | no test | not run | killed / run |")
    print("|---|---:|---:|---:|---:|---:|")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
