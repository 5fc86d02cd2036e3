"""A causil recording in the layouts other libraries train on: Minari datasets and the
``imitation`` library's trajectories, with Gymnasium spaces.

The executed action of a causil recording is the expert's action plus the noise, before
the environment clamps it into its action box (at sigma 3 it reaches beyond 10 in a box of
±1). The exporters give the action the environment applied (clipped into the box; the
recording's ``act_low``/``act_high``) as the action, and the unclipped action, the clean
expert action and the noise per step in the infos, so nothing recorded is lost and no
action lies outside its declared space.
"""

from typing import List, Optional

import numpy as np

from .recording import Episode, Recording


def observation_space(recording: Recording):
    """The observations' ``gymnasium.spaces.Box``: unbounded, (obs_dim,) float64."""
    import gymnasium

    d = recording.info["obs_dim"]
    return gymnasium.spaces.Box(-np.inf, np.inf, (d,), np.float64)


def action_space(recording: Recording):
    """The actions' ``gymnasium.spaces.Box``: the recording's action box (its info's
    ``act_low``/``act_high``), unbounded for a file that states none; float64."""
    import gymnasium

    low, high = _box(recording)
    return gymnasium.spaces.Box(low, high, low.shape, np.float64)


def _box(recording: Recording):
    """The action box's bounds, (act_dim,) each (infinite where the file states none)."""
    k = recording.info["act_dim"]
    low, high = recording.info.get("act_low"), recording.info.get("act_high")
    if not low:
        return np.full(k, -np.inf), np.full(k, np.inf)
    return np.array(low, dtype=np.float64), np.array(high, dtype=np.float64)


def _applied(recording: Recording, episode: Episode, expert_actions: bool) -> np.ndarray:
    """The actions of an episode as the environment applied them: clipped into the box."""
    low, high = _box(recording)
    acts = episode.expert_actions if expert_actions else episode.actions
    return np.clip(acts, low, high)


def _final(recording: Recording, episode: Episode) -> np.ndarray:
    """The episode's observations with the one after its last step, (T + 1, obs_dim)."""
    if episode.obs_with_final is None:
        raise ValueError(
            f"{recording.path}: episode {episode.index} has no final observation (a file "
            "made before causil stored final_obs): record it again")
    return episode.obs_with_final


def _infos(episode: Episode) -> dict:
    """The per-step infos: the unclipped executed action, the expert action, the noise."""
    return {"action_unclipped": episode.actions, "expert_action": episode.expert_actions,
            "noise": episode.noise}


def to_trajectories(recording: Recording, expert_actions: bool = False) -> List[dict]:
    """The recording as one dict per episode in the layout of ``imitation``'s
    ``TrajectoryWithRew``: ``imitation.data.types.TrajectoryWithRew(**d)`` takes each.

    Each dict holds ``obs`` (T + 1, obs_dim) float64 (the last is the observation after
    the last step), ``acts`` (T, act_dim) (the applied action, clipped into the box; the
    clean expert action with ``expert_actions=True``), ``infos`` (T,) an object array of
    dicts (``action_unclipped``, ``expert_action``, ``noise``: (act_dim,) each), ``terminal``
    (bool: the episode ended in a terminal state, not at the step limit) and ``rews`` (T,)
    float64 (the total reward).
    """
    out = []
    for e in recording.episodes:
        infos = _infos(e)
        per_step = np.empty(len(e), dtype=object)
        for t in range(len(e)):
            per_step[t] = {name: values[t] for name, values in infos.items()}
        out.append({"obs": _final(recording, e), "acts": _applied(recording, e, expert_actions),
                    "infos": per_step, "terminal": bool(e.terminated[-1]),
                    "rews": e.rewards["total"]})
    return out


def to_minari(recording: Recording, dataset_id: str, env=None, expert_actions: bool = False,
              **metadata):
    """Writes the recording as a Minari dataset and returns the ``MinariDataset``.

    Args:
        recording: from :func:`causil_py.load_recording`.
        dataset_id: Minari's ``(namespace/)(env_name/)dataset_name-v(version)``.
        env: the Gymnasium environment id (or ``EnvSpec``) the recording was made in, so
            that ``recover_environment`` works; by default the id in the recording's
            ``source`` when it was recorded from Gymnasium by causil_py, else none (the
            spaces then come from the recording).
        expert_actions: label the steps with the expert's clean actions.
        **metadata: passed to ``minari.create_dataset_from_buffers`` (``author``,
            ``algorithm_name``, ``description``, ...).

    Each episode keeps its terminations and truncations apart (an episode that reached the
    step limit is truncated, not terminated), its seed (the recording's environment reset
    seed), its actions as applied (clipped into the box) and, in ``infos``,
    ``action_unclipped``, ``expert_action`` and ``noise`` per step (Minari's infos have
    T + 1 rows, the first for the reset, which carries zeros).
    """
    import minari
    from minari.data_collector import EpisodeBuffer

    if env is None:
        env = _gymnasium_id(recording)
    buffers = []
    for e in recording.episodes:
        infos = {name: np.vstack([np.zeros((1, v.shape[1])), v])
                 for name, v in _infos(e).items()}
        buffers.append(EpisodeBuffer(
            id=e.index, seed=int(e.record["env_seed"]), observations=_final(recording, e),
            actions=_applied(recording, e, expert_actions), rewards=list(e.rewards["total"]),
            terminations=list(e.terminated), truncations=list(e.truncated), infos=infos))
    metadata.setdefault("description", _description(recording))
    return minari.create_dataset_from_buffers(
        dataset_id, buffers, env=env, observation_space=observation_space(recording),
        action_space=action_space(recording), **metadata)


def _gymnasium_id(recording: Recording) -> Optional[str]:
    """The Gymnasium id of a recording causil_py made from a Gymnasium env, else None."""
    source = recording.info.get("source") or ""
    if not source.startswith("gymnasium "):
        return None
    return source.split()[1]


def _description(recording: Recording) -> str:
    """What the dataset is, from the recording info."""
    info = recording.info
    noise = info["noise"]
    where = info.get("source") or f"causil's {info['env']}"
    return (f"Demonstrations of {info['expert']} in {where} under causil's temporally "
            f"correlated noise (sigma {noise['sigma']}, horizon {noise['horizon']}, "
            f"{noise['dims']} draws), exported by causil_py.")
