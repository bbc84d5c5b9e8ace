"""When the CPU inference fast paths may run instead of plain aten ops.

The fused oneDNN linear, the int16 ReLU of 16-bit floats, the layered per-pixel max and the
Winograd convolution have no backward, are not what ONNX export or ``torch.compile`` should trace
(both lower the plain ops themselves), and only pay off on the CPU. One predicate decides for all;
``plain_ops()`` turns them off for a block (counting the network's multiply-accumulates, which
must be those of the plain layers whatever kernels run them).
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Iterator

import torch

_plain = contextvars.ContextVar("harpnext_plain_ops", default=False)


def cpu_inference(x: torch.Tensor) -> bool:
    """``x`` is on the CPU, autograd is off, neither ONNX export nor ``torch.compile`` traces, and
    no ``plain_ops()`` block is open."""
    # tracers first: under torch.compile the context variable below would break the graph
    if torch.compiler.is_compiling() or torch.onnx.is_in_onnx_export():
        return False
    return x.device.type == "cpu" and not torch.is_grad_enabled() and not _plain.get()


@contextlib.contextmanager
def plain_ops() -> Iterator[None]:
    """Run the network as plain aten ops inside the block (the fast paths off)."""
    token = _plain.set(True)
    try:
        yield
    finally:
        _plain.reset(token)
