"""The folded inference network through ``torch.compile`` (Inductor), opt-in.

Inductor fuses the element-wise tails (bias, Hardswish, the attention product) into generated
kernels and, with ``freezing``, folds the weights in as constants and pre-packs them for oneDNN.
Measured side by side on 2 CPU cores on the nuScenes reference scan (``benchmarks/compile_speed.py``):
1.00-1.07x in fp32 (within the noise), 1.16-1.40x in bf16 (README, "Speed work").

Shapes are compiled static: every rung of the shape ladder (``harpnext.model.preprocess``) that a
log touches compiles once (15-60 s of 2 CPU cores for a nuScenes scan); Inductor keeps its
kernels in its on-disk cache, so later processes on the same machine start faster. In one direct test
of the folded fp32 network, dynamic shapes compiled no faster (56 s against 61 s) and ran 1.1x
where static shapes ran 1.3x over eager, so a worker pays a few compiles and keeps the speed.
"""

from __future__ import annotations

from typing import Any

import torch

from harpnext.errors import CompileError
from harpnext.model.network import HARPNeXt
from harpnext.model.preprocess import PointBatch


class CompiledNetwork:
    """Calls ``network(batch, with_aux=False)["logits"]`` through ``torch.compile``."""

    def __init__(self, network: HARPNeXt):
        self._compiled: Any = torch.compile(network, dynamic=False)

    def logits(self, batch: PointBatch) -> torch.Tensor:
        """The network's logits for ``batch``; a backend that cannot build raises ``CompileError``."""
        import torch._dynamo.exc as dynamo_exc
        import torch._inductor.config as inductor_config

        try:
            with inductor_config.patch(freezing=True):
                return self._compiled(batch, with_aux=False)["logits"]
        except dynamo_exc.BackendCompilerFailed as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise CompileError(
                f"torch.compile could not build the network here ({first[:200]})",
                hint="run without --compile",
            ) from exc
