"""Reads a causil policy file with Python's safetensors package, as a user would.

    python3 read_policy.py POLICY EXPECTED_JSON COPY

EXPECTED_JSON holds {"obs": [[...], ...], "act": [[...], ...], "env": ..., "algo": ...}:
observations and the actions causil computed for them. The script checks the metadata,
the tensors (all float32, shapes chaining from obs_dim to act_dim), recomputes the actions
with numpy, and writes the tensors and metadata back with safetensors' own writer to COPY
(which causil then reads). Exit status: 0 all good, 1 a check failed, 3 a package is missing.
"""

import json
import sys

try:
    import numpy as np
    from safetensors import safe_open
    from safetensors.numpy import load_file, save_file
except ImportError as e:
    print(f"missing Python package ({e}): pip install safetensors numpy", file=sys.stderr)
    sys.exit(3)


def fail(message):
    print(f"read_policy.py: {message}", file=sys.stderr)
    sys.exit(1)


def main():
    path, expected_path, copy_path = sys.argv[1:4]
    with open(expected_path) as f:
        expected = json.load(f)
    with safe_open(path, framework="np") as f:
        raw_meta = f.metadata()
    meta = json.loads(raw_meta["causil"])
    tensors = load_file(path)

    for key in ("env", "algo"):
        if meta[key] != expected[key]:
            fail(f"metadata {key} is {meta[key]!r}, expected {expected[key]!r}")
    for name, t in tensors.items():
        if t.dtype != np.float32:
            fail(f"{name} has dtype {t.dtype}")
    n_layers = len(meta["net"]["hidden"]) + 1
    width = meta["obs_dim"]
    for i in range(n_layers):
        w, b = tensors[f"layers.{i}.weight"], tensors[f"layers.{i}.bias"]
        if w.shape[1] != width or b.shape != (w.shape[0],):
            fail(f"layer {i}: weight {w.shape}, bias {b.shape}, input width {width}")
        width = w.shape[0]
    if width != meta["act_dim"]:
        fail(f"last layer gives {width}, act_dim is {meta['act_dim']}")

    x = (np.asarray(expected["obs"], dtype=np.float64) - tensors["obs_mean"]) / tensors["obs_std"]
    x = x.astype(np.float32)
    for i in range(n_layers):
        x = x @ tensors[f"layers.{i}.weight"].T + tensors[f"layers.{i}.bias"]
        if i < n_layers - 1:
            x = np.maximum(x, 0.0)
    if meta["net"]["output"] == "tanh":
        x = np.tanh(x)
    if "act_scale" in tensors:
        x = tensors["act_offset"] + tensors["act_scale"] * x
    err = float(np.max(np.abs(x - np.asarray(expected["act"]))))
    if not err <= 1e-5:
        fail(f"numpy actions differ from causil's by {err}")

    save_file(tensors, copy_path, metadata=raw_meta)
    print(json.dumps({"tensors": len(tensors), "max_abs_err": err}))


main()
