"""``precision="auto"``: the fastest inference precision a device runs natively.

fp16 on CUDA (tensor cores); bf16 on CPUs with native bf16 matrix instructions (Intel AMX, or
AVX-512 BF16), where oneDNN runs bf16 convolutions at about twice the fp32 speed; fp32 on every
other CPU, where bf16 would be emulated and slower. The label agreement this costs is measured in
the README (section "Precision").
"""

from __future__ import annotations

from pathlib import Path

import torch

PRECISION_CHOICES = ("auto", "fp32", "bf16", "fp16")
_BF16_FLAGS = ("amx_bf16", "avx512_bf16")


def cpu_flags(cpuinfo: str | Path = "/proc/cpuinfo") -> frozenset[str]:
    """The CPU feature flags of the first processor in ``/proc/cpuinfo`` (empty where unreadable)."""
    try:
        text = Path(cpuinfo).read_text(errors="replace")
    except OSError:
        return frozenset()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features"):
            return frozenset(value.split())
    return frozenset()


def cpu_has_native_bf16(flags: frozenset[str] | None = None, capability: str | None = None) -> bool:
    """True when the CPU has bf16 matrix units: AMX-BF16 or AVX-512 BF16 in its flags, or torch
    reporting the AMX capability level."""
    flags = cpu_flags() if flags is None else flags
    if any(f in flags for f in _BF16_FLAGS):
        return True
    if capability is None:
        try:
            capability = torch.backends.cpu.get_cpu_capability()
        except (AttributeError, RuntimeError):
            capability = ""
    return "AMX" in capability.upper()


def resolve_precision(
    precision: str,
    device: torch.device,
    *,
    flags: frozenset[str] | None = None,
    capability: str | None = None,
) -> str:
    """``auto`` -> fp16 on CUDA, bf16 on a CPU with native bf16, else fp32; other values unchanged."""
    if precision != "auto":
        return precision
    if device.type == "cuda":
        return "fp16"
    if device.type == "cpu" and cpu_has_native_bf16(flags, capability):
        return "bf16"
    return "fp32"
