"""The numpy-only ONNX reader (used where the `onnx` package is absent) against the `onnx` package itself."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
from nsl_segmenter.core import DEFAULT_MODEL_PATH
from nsl_segmenter.onnx_weights import OnnxWeightsError, module_weights, read_onnx
from onnx import numpy_helper


@pytest.fixture(scope="module")
def shipped() -> onnx.ModelProto:
    return onnx.load(str(DEFAULT_MODEL_PATH))


def test_reader_matches_the_onnx_package(shipped: onnx.ModelProto) -> None:
    g = read_onnx(DEFAULT_MODEL_PATH)
    ref = {i.name: numpy_helper.to_array(i) for i in shipped.graph.initializer}
    assert set(g.initializers) == set(ref)
    for name, arr in ref.items():
        got = g.initializers[name]
        assert got.dtype == arr.dtype and got.shape == arr.shape, name
        np.testing.assert_array_equal(got, arr, err_msg=name)
    assert [(n.name, n.op_type, n.inputs, n.outputs) for n in g.nodes] == [
        (n.name, n.op_type, list(n.input), list(n.output)) for n in shipped.graph.node]
    assert g.metadata == {p.key: p.value for p in shipped.metadata_props}


def test_module_weights_are_the_dequantized_torch_layout(shipped: onnx.ModelProto) -> None:
    w, meta = module_weights(DEFAULT_MODEL_PATH)
    assert meta["nsl.precision"] == "int8-qdq"
    # 4 patch embeddings (conv + norm); 8 blocks of 11 weight modules, less the spatial-reduction conv and
    # its norm in the last stage's 2 (sr ratio 1); 4 stage norms, 4 fused decoder projections, the classifier
    assert len(w) == 4 * 2 + 8 * 11 - 2 * 2 + 4 + 4 + 1
    q = w["encoder.encoder.block.0.0.attention.self.query"]
    assert q["weight"].shape == (32, 32) and q["bias"].shape == (32,)  # Linear (out, in)
    assert w["classifier"]["weight"].shape == (20, 256, 1, 1)
    # the patch-embedding conv by hand: (q - zero point) * per-output-channel scale
    inits = {i.name: numpy_helper.to_array(i) for i in shipped.graph.initializer}
    base = "encoder.encoder.patch_embeddings.0.proj.weight"
    want = ((inits[base + "_quantized"].astype(np.float32) - inits[base + "_zero_point"][:, None, None, None])
            * inits[base + "_scale"][:, None, None, None])
    np.testing.assert_allclose(w["encoder.encoder.patch_embeddings.0.proj"]["weight"], want, rtol=0, atol=0)


@pytest.mark.parametrize("content", [b"", b"\x0a\xff\xff\xff", b"not an onnx file at all"])
def test_garbage_is_a_clear_error(tmp_path: Path, content: bytes) -> None:
    p = tmp_path / "bad.onnx"
    p.write_bytes(content)
    with pytest.raises(OnnxWeightsError, match="bad.onnx"):
        read_onnx(p)


def test_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(OnnxWeightsError, match="cannot read"):
        read_onnx(tmp_path / "absent.onnx")
