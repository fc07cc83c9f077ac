#!/usr/bin/env python3
"""A reader of dha model files written from docs/model-format.md alone, with numpy only.

It checks a file as dha does (format, version, both checksums, the declared tensors) and runs
the model's *dense form*: every layer y = act(W x + b) with plain matrices, as any MLP runtime
would. dha's own tests run it against `dha predict` on the same initial states.

    python3 docs/dha_model.py info MODEL.safetensors
    python3 docs/dha_model.py forecast MODEL.safetensors X0.npy STEPS OUT.npy

`forecast` reads initial states [n, |X|] (or [|X|]) in the dataset's original units and writes
float64 forecasts [n, STEPS + 1, |X|], the initial states first, as `dha predict --initial` does.
"""

import hashlib
import json
import struct
import sys

import numpy as np

FORMAT = "dha-model"
FORMAT_VERSION = 1
DTYPES = {"F32": np.dtype("<f4"), "F64": np.dtype("<f8"), "U8": np.dtype("u1")}


class ModelFileError(Exception):
    pass


def load(path):
    """The header (a dict) and the tensors (name -> numpy array) of a checked dha model file."""
    with open(path, "rb") as f:
        data = f.read()
    if len(data) < 8:
        raise ModelFileError("truncated: no safetensors header length")
    (n,) = struct.unpack("<Q", data[:8])
    if 8 + n > len(data):
        raise ModelFileError("truncated: the header runs past the end of the file")
    st = json.loads(data[8 : 8 + n].decode("utf-8"))
    body = data[8 + n :]
    entry = st.get("__metadata__", {}).get("dha")
    if entry is None:
        raise ModelFileError("not a dha model: no `dha` metadata entry")
    envelope = json.loads(entry)
    if envelope.get("format") != FORMAT:
        raise ModelFileError(f"not a dha model: format {envelope.get('format')!r}")
    if envelope.get("format_version") != FORMAT_VERSION:
        raise ModelFileError(f"model format version {envelope.get('format_version')}, this reader reads {FORMAT_VERSION}")
    header_text = envelope["header"]
    if hashlib.sha256(header_text.encode("utf-8")).hexdigest() != envelope["header_sha256"]:
        raise ModelFileError("header checksum mismatch")
    if hashlib.sha256(body).hexdigest() != envelope["tensors_sha256"]:
        raise ModelFileError("tensor data checksum mismatch")
    header = json.loads(header_text)
    tensors = {}
    end = 0
    for name, info in st.items():
        if name == "__metadata__":
            continue
        dtype = DTYPES.get(info["dtype"])
        if dtype is None:
            raise ModelFileError(f"tensor {name}: unexpected dtype {info['dtype']}")
        start, stop = info["data_offsets"]
        count = int(np.prod(info["shape"], dtype=np.int64))
        if stop - start != count * dtype.itemsize or stop > len(body):
            raise ModelFileError(f"tensor {name}: its offsets do not fit its shape")
        end = max(end, stop)
        tensors[name] = np.frombuffer(body[start:stop], dtype=dtype).reshape(info["shape"])
    if end != len(body):
        raise ModelFileError("bytes past the last tensor")
    declared = header["tensors"]
    present = {k: {"dtype": st[k]["dtype"], "shape": st[k]["shape"]} for k in tensors}
    if declared != present:
        raise ModelFileError("the tensors are not the ones the header declares")
    return header, tensors


def activation(name, y):
    if name is None:
        return y
    if name == "relu":
        return np.maximum(y, 0.0)
    if name == "elu":
        return np.where(y > 0.0, y, np.expm1(np.minimum(y, 0.0)))
    raise ModelFileError(f"unknown activation {name!r}")


def dense_layer(tensors, layer, x):
    """x: [n, in] -> [n, out]."""
    w = tensors[layer["weight"]].astype(np.float64)
    b = tensors[layer["bias"]].astype(np.float64)
    return activation(layer["activation"], x @ w.T + b)


def forecast(header, tensors, x0, steps):
    """Forecasts of the dense form, in float64: x0 [n, |X|] in original units -> [n, steps + 1, |X|]."""
    if header.get("kind") == "noop":
        raise ModelFileError("a no-op job's stand-in model has no dynamics")
    x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
    d = header["sizes"]["state"]
    if x0.shape[1] != d:
        raise ModelFileError(f"states of {x0.shape[1]} dimensions for a model of {d}")
    std = header.get("standardization")
    mean = tensors[std["mean"]] if std else np.zeros(d)
    scale = tensors[std["std"]] if std else np.ones(d)
    dense = header["dense"]
    z = (x0 - mean) / scale
    for layer in dense["encoder"]:
        z = dense_layer(tensors, layer, z)
    out = np.empty((x0.shape[0], steps + 1, d))
    out[:, 0] = x0
    for t in range(1, steps + 1):
        z = dense_layer(tensors, dense["koopman"], z)
        x = z
        for layer in dense["decoder"]:
            x = dense_layer(tensors, layer, x)
        out[:, t] = x * scale + mean
    return out


def main(argv):
    if len(argv) >= 2 and argv[0] == "info":
        header, tensors = load(argv[1])
        print(json.dumps({k: header[k] for k in ("kind", "sizes", "group", "record") if k in header}, indent=2))
        print(f"{len(tensors)} tensors, {sum(t.nbytes for t in tensors.values())} bytes")
        return 0
    if len(argv) == 5 and argv[0] == "forecast":
        header, tensors = load(argv[1])
        x0 = np.load(argv[2])
        traj = forecast(header, tensors, x0, int(argv[3]))
        np.save(argv[4], traj)
        return 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv[1:]))
    except ModelFileError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(1)
