"""``compile_network=True``: the same predictions through ``torch.compile``, and a typed error when the
backend cannot build (no C++ compiler). Compiles a micro network (8 x 32 pixels, 8 channels)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from harpnext import Segmenter
from harpnext.errors import CompileError, HarpnextError
from tests.helpers.training import MICRO_PRESET as MICRO


def _scan(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xyz = rng.normal(scale=8.0, size=(n, 3)).astype(np.float32)
    return np.concatenate([xyz, rng.uniform(0, 255, (n, 1)).astype(np.float32)], axis=1)


def _pair() -> tuple[Segmenter, Segmenter]:
    torch.manual_seed(0)
    eager = Segmenter(MICRO, device="cpu")
    compiled = Segmenter(MICRO, device="cpu", model=eager.model, compile_network=True)
    return eager, compiled


def test_compiled_predictions_match_eager():
    eager, compiled = _pair()
    scans = [_scan(300, 1), _scan(300, 2)]
    scans[1][5] = np.nan  # a point left out: labelled 255 on both paths
    for want, got in zip(eager.predict(scans), compiled.predict(scans), strict=True):
        np.testing.assert_array_equal(got.labels, want.labels)
        np.testing.assert_allclose(got.scores, want.scores, rtol=0, atol=1e-5)
    assert compiled.predict([scans[1]])[0].labels[5] == 255
    compiled.refresh()  # weights changed in place: the compiled network is rebuilt from the new fold
    with torch.no_grad():
        for p in eager.model.parameters():
            p.mul_(0.5)
    eager.refresh()
    np.testing.assert_allclose(
        compiled.predict(scans[:1])[0].scores, eager.predict(scans[:1])[0].scores, rtol=0, atol=1e-5
    )


def test_a_backend_that_cannot_build_is_a_compile_error():
    import torch._dynamo
    import torch._inductor.config as inductor_config

    torch._dynamo.reset()
    _, compiled = _pair()
    # no C++ compiler, and no kernels from an earlier build in the on-disk cache
    no_compiler = {"cpp.cxx": ("/nonexistent/harpnext-test-c++",), "fx_graph_cache": False}
    with inductor_config.patch(no_compiler), pytest.raises(CompileError) as err:
        compiled.predict([_scan(200, 3)])
    assert isinstance(err.value, HarpnextError)
    assert str(err.value).startswith("torch.compile could not build the network here (")
    assert str(err.value).endswith("; run without --compile")
    torch._dynamo.reset()


def test_the_folded_network_traces_as_one_graph():
    """No graph break: the CPU fast paths' checks must not stop Dynamo (they did once, through a
    context variable, and the compiled network fell back to eager frame by frame)."""
    import torch._dynamo

    from harpnext.model.preprocess import preprocess

    torch._dynamo.reset()
    seg = Segmenter(MICRO, device="cpu")
    batch = preprocess(torch.from_numpy(_scan(300, 4)), [300], seg.preset)
    traced = torch.compile(seg.inference_model, fullgraph=True, backend="eager", dynamic=False)
    with torch.inference_mode():
        got = traced(batch, with_aux=False)["logits"]
        want = seg.inference_model(batch, with_aux=False)["logits"]
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    torch._dynamo.reset()
