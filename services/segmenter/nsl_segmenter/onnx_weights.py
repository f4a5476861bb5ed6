"""The weights of an exported segmenter ONNX file, read with the standard library and numpy alone.

The accelerator machine has PyTorch, transformers, numpy and OpenCV but not the `onnx` package, and
the shipped INT8 model is the only copy of the trained weights (its fp32 checkpoint is lost). So this
module decodes just enough of the ONNX protobuf (graph nodes, initializers, metadata) to dequantize
every weight and name the torch module it belongs to:

    w = module_weights(path)      # {"encoder.encoder.block.0.0.attention.self.query": {"weight": ..., "bias": ...}, ...}

Weights come back in torch's layout (Linear (out, in), Conv (out, in/groups, kh, kw)), float32.
Module paths are those of the exported module (`nsl_segmenter.export.fuse_decode_head`): the
exporter names each node `/<module path with "/">/<OpType>`, e.g.
`/encoder/encoder/block.0.0/attention/self/query/MatMul/MatMulAddFusion`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["OnnxNode", "OnnxGraph", "read_onnx", "weight_values", "module_weights", "OnnxWeightsError"]


class OnnxWeightsError(ValueError):
    """The file is not an ONNX model this reader understands; the message says what and where."""


# TensorProto.DataType -> numpy dtype (the types an exported, quantized model stores)
_DTYPES = {1: np.float32, 2: np.uint8, 3: np.int8, 4: np.uint16, 5: np.int16, 6: np.int32, 7: np.int64,
           9: np.bool_, 10: np.float16, 11: np.float64, 12: np.uint32, 13: np.uint64}


@dataclass
class OnnxNode:
    name: str
    op_type: str
    inputs: list[str]
    outputs: list[str]
    attrs: dict[str, object] = field(default_factory=dict)  # int / float / bytes / list attributes only


@dataclass
class OnnxGraph:
    nodes: list[OnnxNode]
    initializers: dict[str, np.ndarray]
    metadata: dict[str, str]


def _varint(buf: memoryview, i: int) -> tuple[int, int]:
    shift = result = 0
    while True:
        b = buf[i]
        i += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, i
        shift += 7
        if shift > 70:
            raise OnnxWeightsError("malformed varint in the protobuf")


def _fields(buf: memoryview):
    """Yield (field number, wire type, value) of one protobuf message; value: int or memoryview."""
    i, n = 0, len(buf)
    while i < n:
        key, i = _varint(buf, i)
        num, wt = key >> 3, key & 7
        if wt == 0:
            v, i = _varint(buf, i)
        elif wt == 1:
            v, i = buf[i:i + 8], i + 8
        elif wt == 2:
            ln, i = _varint(buf, i)
            v, i = buf[i:i + ln], i + ln
        elif wt == 5:
            v, i = buf[i:i + 4], i + 4
        else:
            raise OnnxWeightsError(f"unsupported protobuf wire type {wt} (field {num})")
        if i > n:
            raise OnnxWeightsError("truncated protobuf message")
        yield num, wt, v


def _packed_varints(v) -> list[int]:
    if isinstance(v, int):
        return [v]
    out, i = [], 0
    while i < len(v):
        x, i = _varint(v, i)
        out.append(x)
    return out


def _signed(x: int) -> int:
    return x - (1 << 64) if x >= 1 << 63 else x


def _tensor(buf: memoryview) -> tuple[str, np.ndarray]:
    dims: list[int] = []
    dtype, name, raw = 0, "", None
    floats: list[float] = []
    ints: list[int] = []
    for num, _wt, v in _fields(buf):
        if num == 1:
            dims += [_signed(d) for d in _packed_varints(v)]
        elif num == 2:
            dtype = v
        elif num == 8:
            name = bytes(v).decode()
        elif num == 9:
            raw = bytes(v)
        elif num == 4:  # float_data, packed or one fixed32
            floats += list(struct.unpack(f"<{len(v) // 4}f", bytes(v)))
        elif num in (5, 7):  # int32_data / int64_data (also carries int8 / uint8 / float16 bit patterns)
            ints += [_signed(x) for x in _packed_varints(v)]
        elif num == 14 and v == 1:
            raise OnnxWeightsError(f"tensor {name!r} keeps its data in an external file; not supported")
    if dtype not in _DTYPES:
        raise OnnxWeightsError(f"tensor {name!r}: unsupported data type {dtype}")
    dt = np.dtype(_DTYPES[dtype])
    if raw is not None:
        arr = np.frombuffer(raw, dtype=dt.newbyteorder("<")).astype(dt)
    elif floats:
        arr = np.asarray(floats, dtype=dt)
    elif dt == np.float16:
        arr = np.asarray(ints, dtype=np.uint16).view(np.float16)
    else:
        arr = np.asarray(ints, dtype=dt)
    count = int(np.prod(dims)) if dims else 1
    if arr.size != count:
        raise OnnxWeightsError(f"tensor {name!r}: {arr.size} values for dims {dims}")
    return name, arr.reshape(dims)


def _attribute(buf: memoryview) -> tuple[str, object]:
    name, val = "", None
    ints: list[int] = []
    floats: list[float] = []
    for num, _wt, v in _fields(buf):
        if num == 1:
            name = bytes(v).decode()
        elif num == 2:
            val = struct.unpack("<f", bytes(v))[0]
        elif num == 3:
            val = _signed(v)
        elif num == 4:
            val = bytes(v)
        elif num == 8:
            ints += [_signed(x) for x in _packed_varints(v)]
        elif num == 7:
            floats += list(struct.unpack(f"<{len(v) // 4}f", bytes(v)))
    if val is None:
        val = ints or floats or None
    return name, val


def _node(buf: memoryview) -> OnnxNode:
    node = OnnxNode("", "", [], [])
    for num, _wt, v in _fields(buf):
        if num == 1:
            node.inputs.append(bytes(v).decode())
        elif num == 2:
            node.outputs.append(bytes(v).decode())
        elif num == 3:
            node.name = bytes(v).decode()
        elif num == 4:
            node.op_type = bytes(v).decode()
        elif num == 5:
            k, val = _attribute(v)
            node.attrs[k] = val
    return node


def read_onnx(path: str | Path) -> OnnxGraph:
    """Nodes, initializers (numpy arrays) and metadata_props of an ONNX model file."""
    path = Path(path)
    try:
        data = memoryview(path.read_bytes())
    except OSError as exc:
        raise OnnxWeightsError(f"cannot read ONNX model {path}: {exc}") from exc
    nodes: list[OnnxNode] = []
    inits: dict[str, np.ndarray] = {}
    meta: dict[str, str] = {}
    graph = None
    try:
        for num, wt, v in _fields(data):
            if num == 7 and wt == 2:
                graph = v
            elif num == 14 and wt == 2:
                kv = {k: bytes(x).decode() for k, _, x in _fields(v)}
                meta[kv.get(1, "")] = kv.get(2, "")
        if graph is None:
            raise OnnxWeightsError(f"{path}: no graph in the file (not an ONNX model?)")
        for num, _wt, v in _fields(graph):
            if num == 1:
                nodes.append(_node(v))
            elif num == 5:
                name, arr = _tensor(v)
                inits[name] = arr
    except (IndexError, struct.error, UnicodeDecodeError, OnnxWeightsError) as exc:
        raise OnnxWeightsError(f"{path}: not a readable ONNX protobuf ({exc})") from None
    return OnnxGraph(nodes, inits, meta)


def _dequantize(q: np.ndarray, scale: np.ndarray, zp: np.ndarray | None, axis: int) -> np.ndarray:
    x = q.astype(np.float32)
    s = scale.astype(np.float32)
    z = np.zeros_like(s) if zp is None else zp.astype(np.float32)
    if s.ndim == 1 and s.size > 1:  # per-axis
        shape = [1] * x.ndim
        shape[axis % x.ndim] = -1
        s, z = s.reshape(shape), z.reshape(shape)
    return (x - z) * s


def weight_values(graph: OnnxGraph) -> dict[str, np.ndarray]:
    """Every constant tensor a node can read: float initializers, and the float32 outputs of
    DequantizeLinear nodes whose quantized input is an initializer (QDQ weights and biases)."""
    vals = {k: v for k, v in graph.initializers.items() if v.dtype.kind == "f"}
    for n in graph.nodes:
        if n.op_type != "DequantizeLinear" or n.inputs[0] not in graph.initializers:
            continue
        zp = graph.initializers.get(n.inputs[2]) if len(n.inputs) > 2 and n.inputs[2] else None
        axis = n.attrs.get("axis", 1)
        vals[n.outputs[0]] = _dequantize(graph.initializers[n.inputs[0]], graph.initializers[n.inputs[1]], zp,
                                         int(axis) if isinstance(axis, int) else 1)
    return vals


def _module_path(node_name: str) -> str:
    """`/encoder/encoder/block.0.0/attention/self/query/MatMul/MatMulAddFusion` -> `encoder.encoder.block.0.0.attention.self.query`.

    Module names are lower case in transformers' SegFormer; op components (MatMul, Conv, ...) are not."""
    parts = [p for p in node_name.strip("/").split("/") if p]
    while parts and parts[-1][:1].isupper():
        parts.pop()
    return ".".join(parts)


def module_weights(path: str | Path) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, str]]:
    """{module path: {"weight": ..., "bias": ...}} in torch layout, float32, and the file's metadata.

    Covers Conv, Gemm (a fused Linear), MatMul with a constant right operand (+ the Add of its bias)
    and LayerNormalization nodes. Raises OnnxWeightsError when two nodes claim one module."""
    g = read_onnx(path)
    vals = weight_values(g)
    consumers: dict[str, list[OnnxNode]] = {}
    for n in g.nodes:
        for i in n.inputs:
            consumers.setdefault(i, []).append(n)
    out: dict[str, dict[str, np.ndarray]] = {}

    def put(node: OnnxNode, params: dict[str, np.ndarray]) -> None:
        mod = _module_path(node.name)
        if not mod:
            raise OnnxWeightsError(f"{path}: node {node.name!r} ({node.op_type}) has no module path in its name")
        if mod in out:
            raise OnnxWeightsError(f"{path}: two weight nodes map to module {mod!r} (second: {node.name!r})")
        out[mod] = params

    for n in g.nodes:
        w = vals.get(n.inputs[1]) if len(n.inputs) > 1 else None
        b = vals.get(n.inputs[2]) if len(n.inputs) > 2 and n.inputs[2] else None
        if w is None:
            continue
        if n.op_type == "Conv":
            put(n, {"weight": w} | ({"bias": b} if b is not None else {}))
        elif n.op_type == "LayerNormalization":
            put(n, {"weight": w} | ({"bias": b} if b is not None else {}))
        elif n.op_type == "Gemm":
            wt = w if n.attrs.get("transB", 0) else w.T
            put(n, {"weight": np.ascontiguousarray(wt)} | ({"bias": b.reshape(-1)} if b is not None else {}))
        elif n.op_type == "MatMul" and w.ndim == 2:
            params = {"weight": np.ascontiguousarray(w.T)}
            for c in consumers.get(n.outputs[0], []):
                if c.op_type == "Add":
                    other = [vals.get(i) for i in c.inputs if i != n.outputs[0]]
                    if other and other[0] is not None:
                        params["bias"] = other[0].reshape(-1)
            put(n, params)
    return out, g.metadata
