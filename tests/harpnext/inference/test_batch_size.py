"""The label job's default batch size: one scan per call on a CPU (batching there is slower and
multiplies memory); a positive, bounded size on CUDA."""

import pytest
import torch

from harpnext.inference.batch_size import MAX_CUDA_BATCH, auto_batch_size
from harpnext.presets import get_preset


@pytest.mark.parametrize("name", ["nuscenes", "semantickitti"])
def test_cpu_default_is_one(name):
    assert auto_batch_size(torch.device("cpu"), get_preset(name), "fp32") == 1
    assert auto_batch_size(torch.device("cpu"), get_preset(name), "bf16") == 1


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_default_is_bounded_by_memory():
    size = auto_batch_size(torch.device("cuda"), get_preset("nuscenes"), "fp16")
    assert 1 <= size <= MAX_CUDA_BATCH
