"""Reading causil policy files (safetensors) and running them as causil does.

The layout (see causil's ``src/policy/file.rs``): float32 tensors ``layers.<i>.weight``
(out x in), ``layers.<i>.bias`` (out), ``obs_mean`` and ``obs_std`` (obs_dim), and
optionally ``act_offset`` and ``act_scale`` (act_dim, both or neither); the header's
``__metadata__`` maps ``causil`` to the policy metadata as JSON (``format_version``,
``env``, ``obs_dim``, ``act_dim``, ``net: {hidden, output}``, ``algo``, ``config``, ...).
"""

import json
import re
from typing import List, Optional, Tuple

import numpy as np
from safetensors import safe_open

from ._files import check_input

#: Policy file layout versions this reader understands (causil's
#: ``policy_file::FORMAT_VERSION``).
SUPPORTED_FORMAT_VERSIONS = (1,)

#: The output activations causil writes in ``net.output``.
OUTPUTS = ("identity", "tanh")

#: The largest policy file read (causil's ``policy::file::MAX_FILE_LEN``).
MAX_FILE_BYTES = 1 << 30


class Policy:
    """A causil network policy: ``a = offset + scale * out(W_L relu(... W_1 norm(s) + b_1)
    + b_L)``, computed exactly as causil's ``NetPolicy``.

    Attributes:
        meta: the policy metadata (the ``causil`` JSON of the file) as a dict.
        layers: [(weight (out, in) float32, bias (out,) float32)], first layer first.
        obs_mean, obs_std: (obs_dim,) float64 (the file's float32 values).
        output: "identity" or "tanh", the last layer's activation.
        act_offset, act_scale: (act_dim,) float64, or None when the file has no action
            scale.
        path: the file it was read from (None for a policy built by hand).
    """

    def __init__(
        self,
        meta: dict,
        layers: List[Tuple[np.ndarray, np.ndarray]],
        obs_mean: np.ndarray,
        obs_std: np.ndarray,
        output: str,
        act_offset: Optional[np.ndarray] = None,
        act_scale: Optional[np.ndarray] = None,
        path: Optional[str] = None,
    ):
        self.meta = meta
        self.layers = layers
        self.obs_mean = obs_mean
        self.obs_std = obs_std
        self.output = output
        self.act_offset = act_offset
        self.act_scale = act_scale
        self.path = path

    def __repr__(self) -> str:
        """What it is and its shape, not the weights."""
        widths = [self.obs_dim] + [w.shape[0] for w, _ in self.layers]
        return (f"Policy(env={self.meta.get('env')!r}, algo={self.meta.get('algo')!r}, "
                f"layers={' -> '.join(map(str, widths))}, output={self.output!r})")

    @property
    def obs_dim(self) -> int:
        """The observation length (the first layer's input width)."""
        return self.layers[0][0].shape[1]

    @property
    def act_dim(self) -> int:
        """The action length (the last layer's output width)."""
        return self.layers[-1][0].shape[0]

    def __call__(self, obs) -> np.ndarray:
        """The actions for ``obs``.

        Args:
            obs: (obs_dim,) or (N, obs_dim) numbers.

        Returns:
            (act_dim,) or (N, act_dim) float64.

        Raises:
            ValueError: ``obs`` has the wrong shape, or the network gives a non-finite
                number (causil treats that as an error, never as an action).

        As causil: the observation is normalised in float64 and rounded to float32, the
        layers compute in float32 with a ReLU between layers (one that keeps NaN, unlike
        ``max(x, 0)``), the optional tanh maps a non-finite input to NaN, and the action
        scale is applied in float64.
        """
        obs = np.asarray(obs, dtype=np.float64)
        single = obs.ndim == 1
        x = obs[None, :] if single else obs
        if x.ndim != 2 or x.shape[1] != self.obs_dim:
            raise ValueError(
                f"the policy takes observations of length {self.obs_dim}, (obs_dim,) or "
                f"(N, obs_dim); got shape {obs.shape}"
            )
        # Overflow and NaN are not warned about: a non-finite action is an error below.
        with np.errstate(all="ignore"):
            h = ((x - self.obs_mean) / self.obs_std).astype(np.float32)
            last = len(self.layers) - 1
            for i, (weight, bias) in enumerate(self.layers):
                h = h @ weight.T + bias
                if i < last:
                    h = np.where(h < 0, np.float32(0), h)
            if self.output == "tanh":
                h = np.where(np.isfinite(h), np.tanh(h), np.float32(np.nan))
            a = h.astype(np.float64)
            if self.act_scale is not None:
                a = self.act_offset + self.act_scale * a
        if not np.isfinite(a).all():
            row = int(np.argwhere(~np.isfinite(a))[0][0])
            raise ValueError(
                f"the policy gives a non-finite action on observation {row}: {a[row]}"
            )
        return a[0] if single else a


def load_policy(path) -> Policy:
    """Reads a causil policy file.

    Checks the metadata (format version, output activation), that every tensor is float32
    and finite, that the layers chain from ``obs_dim`` to ``act_dim`` through the
    metadata's ``net.hidden`` widths, the normaliser and action scale shapes, and that no
    other tensor is in the file. Any problem raises ValueError naming the file.
    """
    path = str(path)

    def problem(text):
        return ValueError(f"{path}: {text}")

    check_input(path, MAX_FILE_BYTES, "a policy file")
    try:
        with safe_open(path, framework="np") as f:
            raw_meta = f.metadata() or {}
            tensors = {name: f.get_tensor(name) for name in f.keys()}
    except Exception as e:  # safetensors' errors have no common base class
        raise problem(f"not a readable safetensors file ({type(e).__name__}: {e})") from e

    if "causil" not in raw_meta:
        raise problem("no causil metadata: a safetensors file, but not a causil policy")
    try:
        meta = json.loads(raw_meta["causil"])
    except ValueError as e:
        raise problem(f"the causil metadata is not JSON: {e}") from None
    if meta.get("format_version") not in SUPPORTED_FORMAT_VERSIONS:
        raise problem(
            f"policy format version {meta.get('format_version')} is not supported "
            f"(this reader reads {SUPPORTED_FORMAT_VERSIONS})"
        )
    try:
        obs_dim, act_dim = int(meta["obs_dim"]), int(meta["act_dim"])
        hidden = [int(w) for w in meta["net"]["hidden"]]
        output = meta["net"]["output"]
    except (KeyError, TypeError, ValueError) as e:
        raise problem(f"the causil metadata is malformed ({type(e).__name__}: {e})") from None
    if output not in OUTPUTS:
        raise problem(f"output activation {output!r} is not one of {OUTPUTS}")

    for name, t in tensors.items():
        if t.dtype != np.float32:
            raise problem(f"tensor {name} has dtype {t.dtype}; policy tensors are float32")
        if not np.isfinite(t).all():
            raise problem(f"tensor {name} holds a non-finite number")

    def take(name, shape):
        if name not in tensors:
            raise problem(f"tensor {name} is missing")
        t = tensors.pop(name)
        if t.shape != tuple(shape):
            raise problem(f"tensor {name} has shape {list(t.shape)}, expected {list(shape)}")
        return t

    n_layers = sum(1 for name in tensors if re.fullmatch(r"layers\.\d+\.weight", name))
    widths = [obs_dim] + hidden + [act_dim]
    if n_layers != len(widths) - 1:
        raise problem(
            f"{n_layers} layers, but the metadata's net.hidden {hidden} implies "
            f"{len(widths) - 1}"
        )
    layers = [
        (
            take(f"layers.{i}.weight", (widths[i + 1], widths[i])),
            take(f"layers.{i}.bias", (widths[i + 1],)),
        )
        for i in range(n_layers)
    ]
    obs_mean = take("obs_mean", (obs_dim,)).astype(np.float64)
    obs_std = take("obs_std", (obs_dim,)).astype(np.float64)
    if not (obs_std > 0).all():
        raise problem("obs_std holds a number that is not positive")
    act_offset = act_scale = None
    has_scale = ("act_offset" in tensors, "act_scale" in tensors)
    if has_scale == (True, True):
        act_offset = take("act_offset", (act_dim,)).astype(np.float64)
        act_scale = take("act_scale", (act_dim,)).astype(np.float64)
    elif any(has_scale):
        raise problem("act_offset and act_scale come together; the file has one")
    if tensors:
        raise problem(f"unexpected tensor {sorted(tensors)[0]}")
    return Policy(meta, layers, obs_mean, obs_std, output, act_offset, act_scale, path)
