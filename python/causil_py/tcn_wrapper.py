"""A Gymnasium wrapper that confounds any environment's actions with causil's TCN.

``TcnWrapper(env, sigma=...)`` adds ``n_t`` (:class:`causil_py.noise.Tcn`) to every action
given to :meth:`step`: the action passed in is the expert's clean action, the executed
action is that plus the noise (clipped into a ``Box`` action space before the inner
environment sees it, as causil's actuators clamp), and ``info`` reports all three. Episode
k after ``reset(seed=s)`` resets the inner environment with causil's episode seed
``episode_seeds(s, k)[0]`` and the noise with ``episode_seeds(s, k)[1]``, so a run is
repeatable from its seed, episode by episode. Needs the ``gymnasium`` package.
"""

from typing import Optional, Sequence

import gymnasium
import numpy as np

from .noise import Tcn, episode_seeds


class TcnWrapper(gymnasium.Wrapper):
    """Adds TCN noise to the actions of a Gymnasium environment with a ``Box`` action space.

    Args:
        env: the environment.
        sigma: standard deviation of each draw (>= 0; 0 records the clean expert).
        horizon: H, the draws each step carries (the instrument lag; 1, the paper's).
        dims: ``"shared"`` or ``"independent"`` draws across action dimensions.
        weights: ``(w_0, w_1)`` of the newest draw and of each older one.
        seed: the run's seed, used until a ``reset(seed=...)`` gives another.
        clip: clip the executed action into the action space before stepping (the
            recorded action stays unclipped, as in causil's recordings).

    After each :meth:`step`, ``info`` holds ``expert_action`` (the action given),
    ``noise`` (``n_t``) and ``action`` (their sum), (act_dim,) float64 each; after
    :meth:`reset`, ``info`` holds ``episode`` (k), ``env_seed`` and ``noise_seed``.
    """

    def __init__(self, env: gymnasium.Env, sigma: float, horizon: int = 1,
                 dims: str = "shared", weights: Sequence[float] = (1.0, 1.0),
                 seed: int = 0, clip: bool = True):
        super().__init__(env)
        space = env.action_space
        if not isinstance(space, gymnasium.spaces.Box) or len(space.shape) != 1:
            raise ValueError(
                f"TCN noise needs a one-dimensional Box action space, got {space}")
        self.tcn = Tcn(sigma, horizon, space.shape[0], dims, weights)
        self.run_seed = int(seed)
        self.clip = clip
        self.episode = -1
        self.episode_seeds = (0, 0)

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        """Starts the next episode of the run (episode 0 of a new run when ``seed`` is
        given); returns the inner environment's ``(obs, info)``."""
        if seed is not None:
            self.run_seed, self.episode = int(seed), -1
        self.episode += 1
        env_seed, noise_seed = episode_seeds(self.run_seed, self.episode)
        self.episode_seeds = (env_seed, noise_seed)
        self.tcn.reset(noise_seed)
        obs, info = self.env.reset(seed=env_seed, options=options)
        info = dict(info, episode=self.episode, env_seed=env_seed, noise_seed=noise_seed)
        return obs, info

    def step(self, action):
        """Steps with ``action + n_t``; ``action`` is the expert's clean action."""
        expert_action = np.asarray(action, dtype=np.float64).reshape(-1)
        if expert_action.shape != self.action_space.shape:
            raise ValueError(
                f"an action of shape {expert_action.shape}, but the action space is "
                f"{self.action_space.shape}")
        noise = self.tcn.sample()
        executed = expert_action + noise
        applied = executed
        if self.clip:
            applied = np.clip(executed, self.action_space.low, self.action_space.high)
        obs, reward, terminated, truncated, info = self.env.step(
            applied.astype(self.action_space.dtype))
        info = dict(info, expert_action=expert_action, noise=noise, action=executed)
        return obs, reward, terminated, truncated, info
