#!/usr/bin/env bash
# On a connected machine: download every dependency of harpnext except torch as wheels for
# Python 3.12 / manylinux x86-64, into a folder to carry to the offline CUDA machine.
#   benchmarks/gpu/download_wheels.sh [DEST]      (default: benchmarks/gpu/wheels)
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
dest="${1:-$here/wheels}"
mkdir -p "$dest"
# The runtime dependencies from pyproject.toml (torch excluded: the CUDA machine has its own), plus
# the test and onnx extras.
deps=$(python3 - "$root/pyproject.toml" <<'PY'
import sys, tomllib
p = tomllib.load(open(sys.argv[1], "rb"))["project"]
reqs = list(p["dependencies"]) + [r for k in ("test", "onnx") for r in p.get("optional-dependencies", {}).get(k, [])]
print("\n".join(r for r in reqs if not r.replace(" ", "").lower().startswith("torch")))
PY
)
echo "$deps" > "$dest/requirements.txt"
pip download --only-binary=:all: --python-version 3.12 --platform manylinux2014_x86_64 \
    --platform manylinux_2_17_x86_64 --platform manylinux_2_28_x86_64 --implementation cp \
    -d "$dest" -r "$dest/requirements.txt"
# torch's own dependencies are already on the CUDA machine; a wheel that pulled torch in is removed.
rm -f "$dest"/torch-*.whl "$dest"/nvidia_*.whl "$dest"/triton-*.whl
# harpnext itself runs from the checkout (PYTHONPATH), so no wheel of it is needed.
echo "wheels in $dest: $(ls "$dest"/*.whl | wc -l)"
