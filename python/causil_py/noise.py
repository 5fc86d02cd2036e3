"""causil's temporally correlated noise (TCN) in numpy, and causil's seeding.

The process is causil's ``env::noise::Tcn``: ``n_t = w_0 u_t + w_1 (u_{t-1} + ... +
u_{t-H})`` with ``u ~ N(0, sigma^2)``, one draw per step shared by every action dimension
or one per dimension, the H pre-episode draws made at reset so the process is stationary
from the first step. Episode k of a run with seed ``seed`` resets the environment with
``episode_seeds(seed, k)[0]`` and the noise with ``episode_seeds(seed, k)[1]``, as causil
does. The draws come from numpy's PCG64 generator, not causil's ChaCha8: the process, its
statistics and the seeds are causil's, the numbers are not.
"""

from collections import deque
from typing import Sequence, Tuple

import numpy as np

_MASK = (1 << 64) - 1

#: How the draws map onto action dimensions (causil's ``--noise-dims``).
NOISE_DIMS = ("shared", "independent")


def derive(seed: int, name: str, index: int) -> int:
    """The seed of stream ``name``, item ``index``, from ``seed``: causil's
    ``seeds::derive`` (SplitMix64 over an FNV-1a hash of the name), to the bit."""
    h = 0xCBF29CE484222325
    for b in name.encode():
        h = ((h ^ b) * 0x100000001B3) & _MASK
    rot = ((h << 17) | (h >> 47)) & _MASK
    z = (seed & _MASK) ^ rot ^ ((index * 0x9E3779B97F4A7C15) & _MASK)
    for _ in range(2):
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
        z ^= z >> 31
    return z


def episode_seeds(seed: int, index: int) -> Tuple[int, int]:
    """(environment reset seed, noise seed) of episode ``index`` of a run seeded ``seed``:
    causil's ``rollout::episode_seeds``."""
    return derive(seed, "env-reset", index), derive(seed, "noise", index)


class Tcn:
    """The TCN process for actions of length ``act_dim``; :meth:`reset` before each
    episode, then one :meth:`sample` per step.

    Args:
        sigma: standard deviation of each draw u (>= 0).
        horizon: H, how many past draws each step carries (the instrument lag).
        act_dim: the action length.
        dims: ``"shared"`` (one draw per step, added to every dimension) or
            ``"independent"`` (one draw per dimension).
        weights: ``(w_0, w_1)``, of the newest draw and of each older one (finite, >= 0).
    """

    def __init__(self, sigma: float, horizon: int, act_dim: int, dims: str = "shared",
                 weights: Sequence[float] = (1.0, 1.0)):
        if not (np.isfinite(sigma) and sigma >= 0):
            raise ValueError(f"noise sigma must be finite and >= 0, got {sigma}")
        if int(horizon) != horizon or horizon < 0:
            raise ValueError(f"the noise horizon must be a whole number >= 0, got {horizon}")
        if dims not in NOISE_DIMS:
            raise ValueError(f"noise dims must be one of {NOISE_DIMS}, got {dims!r}")
        w = tuple(float(x) for x in weights)
        if len(w) != 2 or not all(np.isfinite(x) and x >= 0 for x in w):
            raise ValueError(f"noise weights must be two finite numbers >= 0, got {weights}")
        if act_dim < 1:
            raise ValueError(f"act_dim must be at least 1, got {act_dim}")
        self.sigma, self.horizon, self.act_dim = float(sigma), int(horizon), int(act_dim)
        self.dims, self.weights = dims, w
        self._rng = np.random.default_rng(0)
        self._window = deque()

    @property
    def config(self) -> dict:
        """The process as a causil recording's info states it (``noise``)."""
        out = {"sigma": self.sigma, "horizon": self.horizon, "dims": self.dims}
        if self.weights != (1.0, 1.0):
            out["weights"] = list(self.weights)
        return out

    def variance(self) -> float:
        """Variance of ``n_t`` per dimension: ``(w_0^2 + H w_1^2) sigma^2``."""
        w0, w1 = self.weights
        return (w0 * w0 + self.horizon * w1 * w1) * self.sigma ** 2

    def lag_covariance(self, k: int) -> float:
        """Covariance per dimension of ``n_t`` and ``n_{t-k}``: they share ``u_{t-k}``
        (weights w_1 and w_0) and the H - k draws before it (w_1 both); 0 beyond H."""
        if k == 0:
            return self.variance()
        if k > self.horizon:
            return 0.0
        w0, w1 = self.weights
        return (w0 * w1 + (self.horizon - k) * w1 * w1) * self.sigma ** 2

    def _draw(self) -> np.ndarray:
        n = 1 if self.dims == "shared" else self.act_dim
        return self.sigma * self._rng.standard_normal(n)

    def reset(self, seed: int) -> None:
        """Starts an episode: reseeds and makes the H pre-episode draws."""
        self._rng = np.random.default_rng(seed)
        self._window = deque(self._draw() for _ in range(self.horizon))

    def sample(self) -> np.ndarray:
        """Advances one step and returns ``n_t``, (act_dim,) float64."""
        u = self._draw()
        w0, w1 = self.weights
        older = sum(self._window) if self._window else 0.0
        n = w0 * u + w1 * older
        if self.horizon:
            self._window.appendleft(u)
            self._window.pop()
        return np.broadcast_to(n, (self.act_dim,)).astype(np.float64)
