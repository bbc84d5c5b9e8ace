"""When the CPU inference fast paths may run instead of plain aten ops.

The fused oneDNN linear, the int16 ReLU of 16-bit floats and the layered per-pixel max have no
backward, are not what ONNX export or ``torch.compile`` should trace (both lower the plain ops
themselves), and only pay off on the CPU. One predicate decides for all three.
"""

from __future__ import annotations

import torch


def cpu_inference(x: torch.Tensor) -> bool:
    """``x`` is on the CPU, autograd is off, and neither ONNX export nor ``torch.compile`` traces."""
    return (
        x.device.type == "cpu"
        and not torch.is_grad_enabled()
        and not (torch.onnx.is_in_onnx_export() or torch.compiler.is_compiling())
    )
