"""The default number of scans per network call, chosen for the device and the memory it has.

On a CPU one scan per call is fastest: the convolutions already use every core at batch 1, and a
batch only multiplies the activation memory (measured: batch 4 was 1.2x slower per scan than batch
1 and twice the peak RSS). On CUDA a batch fills the GPU; the size is bounded by the free memory
and an estimate of one scan's activations at the chosen precision.
"""

from __future__ import annotations

import torch

from harpnext.presets import Preset

# Peak activation bytes of one eval-mode scan per range-image pixel at fp32: the widest live maps
# (the 640-channel final fusion input beside its 256-channel output and the stage maps) at ~4 bytes
# per channel, with headroom for the allocator.
_BYTES_PER_PIXEL_FP32 = 6_000
MAX_CUDA_BATCH = 16


def auto_batch_size(device: torch.device, preset: Preset, precision: str = "fp32") -> int:
    """1 on the CPU; on CUDA as many scans as half the free memory holds, at most ``MAX_CUDA_BATCH``."""
    if device.type != "cuda":
        return 1
    free, _total = torch.cuda.mem_get_info(device)
    per_scan = preset.height * preset.width * _BYTES_PER_PIXEL_FP32 // (1 if precision == "fp32" else 2)
    return int(max(1, min(MAX_CUDA_BATCH, (free // 2) // max(per_scan, 1))))
