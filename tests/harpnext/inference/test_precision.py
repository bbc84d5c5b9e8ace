"""``precision="auto"``: fp16 on CUDA, bf16 on CPUs with bf16 matrix units, fp32 elsewhere."""

from __future__ import annotations

import torch

from harpnext.inference.precision import cpu_flags, cpu_has_native_bf16, resolve_precision


def test_auto_by_device_and_cpu_flags():
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    assert resolve_precision("auto", cuda) == "fp16"
    amx = frozenset({"avx2", "amx_bf16", "amx_tile"})
    assert resolve_precision("auto", cpu, flags=amx, capability="AVX512") == "bf16"
    assert resolve_precision("auto", cpu, flags=frozenset({"avx512_bf16"}), capability="AVX512") == "bf16"
    assert resolve_precision("auto", cpu, flags=frozenset({"avx2"}), capability="AVX2") == "fp32"
    assert resolve_precision("auto", cpu, flags=frozenset(), capability="AMX") == "bf16"
    assert resolve_precision("fp32", cuda) == "fp32"  # explicit choices are kept


def test_cpuinfo_parsing(tmp_path):
    f = tmp_path / "cpuinfo"
    f.write_text("processor\t: 0\nflags\t\t: fpu sse avx512_bf16 amx_bf16\n\nprocessor\t: 1\nflags : fpu\n")
    assert cpu_flags(f) == frozenset({"fpu", "sse", "avx512_bf16", "amx_bf16"})
    assert cpu_flags(tmp_path / "missing") == frozenset()
    assert cpu_has_native_bf16(frozenset({"fpu"}), capability="DEFAULT") is False


def test_segmenter_resolves_auto():
    from harpnext import Segmenter

    seg = Segmenter("nuscenes", device="cpu", precision="auto")
    assert seg.precision in ("fp32", "bf16")
    assert seg.precision == resolve_precision("auto", torch.device("cpu"))
