#!/usr/bin/env bash
# On the offline CUDA machine (PyTorch 2.11 / CUDA 13 / Python 3.12 already installed):
#   benchmarks/gpu/run_gpu_bench.sh [WHEELS] [-- extra run_gpu_bench.py args]
# installs the carried wheels (no index), then runs the GPU benchmark; < 8 minutes on one GPU.
# Writes benchmarks/gpu/gpu_bench.json and prints a table.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
wheels="${1:-$here/wheels}"
shift || true
[ "${1:-}" = "--" ] && shift
python="${PYTHON:-python3}"
if [ -d "$wheels" ]; then
    "$python" -m pip install -q --no-index --find-links "$wheels" -r "$wheels/requirements.txt"
fi
"$python" -c "import torch; print('torch', torch.__version__, 'cuda', torch.version.cuda, torch.cuda.is_available())"
cd "$root"
PYTHONPATH="$root" timeout 470 "$python" "$here/run_gpu_bench.py" --out "$here/gpu_bench.json" "$@"
