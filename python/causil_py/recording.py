"""Reading causil recordings: MCAP files of JSON messages on three topics.

The layout (see causil's ``src/data/messages.rs`` and the README section "Files"):

* a metadata record named ``causil`` whose entry ``info`` is the recording info as JSON
  (``format_version``, ``env``, ``obs_dim``, ``act_dim``, ``dt``, ``max_steps``, ``noise``,
  ``expert``, ...);
* ``/step``: one message per step, ``{episode, t, obs, action, expert_action, noise,
  reward: {forward, control, contact, healthy, total}, terminated, truncated}``;
* ``/state``: the simulator state before each step, ``{episode, t, time, qpos, qvel, act,
  ctrl, qacc_warmstart}``;
* ``/episode``: one message per episode, after its steps, ``{episode, env_seed,
  noise_seed, steps, return, reward, terminated}`` and, in newer files, ``final_obs`` (the
  observation after the last step).
"""

import json
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from typing import Dict, List, Optional

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Metadata
from mcap.stream_reader import StreamReader

from ._files import check_input

#: Recording layout versions this reader understands (causil's ``data::FORMAT_VERSION``).
SUPPORTED_FORMAT_VERSIONS = (1,)

STEP_TOPIC = "/step"
STATE_TOPIC = "/state"
EPISODE_TOPIC = "/episode"
#: Name of the metadata record holding the recording info, and the key of the info in it.
METADATA_NAME = "causil"
INFO_KEY = "info"

#: The largest recording read, decompressed chunk and message: causil's limits
#: (``data::reader``), so that a damaged or hostile file costs no more memory here.
MAX_FILE_BYTES = 16 << 30
MAX_CHUNK_BYTES = 64 << 20
MAX_MESSAGE_BYTES = 1 << 20
#: The largest finite float32, the bound of every recorded number.
F32_MAX = 3.4028234663852886e38

#: The fields of a ``/state`` message that hold the state, in causil's order.
STATE_FIELDS = ("time", "qpos", "qvel", "act", "ctrl", "qacc_warmstart")


@dataclass
class Episode:
    """One complete episode of a recording, as numpy arrays (T = number of steps).

    Attributes:
        index: position in the recording, 0, 1, 2, ...
        obs: (T, obs_dim) float64, the observation before each step.
        actions: (T, act_dim) float64, the executed action (expert action plus noise,
            before clamping to the action box).
        expert_actions: (T, act_dim) float64, the expert's clean actions.
        noise: (T, act_dim) float64, ``actions - expert_actions``.
        rewards: term name (``forward``, ``control``, ``contact``, ``healthy``) and
            ``total`` -> (T,) float64.
        terminated: (T,) bool, the episode ended in a terminal state after this step.
        truncated: (T,) bool, the episode reached its step limit after this step.
        states: ``time`` -> (T,) and ``qpos``, ``qvel``, ``act``, ``ctrl``,
            ``qacc_warmstart`` -> (T, n) float64: the simulator state before each step.
        obs_with_final: (T + 1, obs_dim) float64, ``obs`` followed by the observation
            after the last step; None when the file has no ``final_obs``.
        record: the ``/episode`` message as decoded JSON (``env_seed``, ``noise_seed``:
            decimal text in newer files, numbers in older ones; ``steps``, ``return``,
            ``reward`` by term, ``terminated``, ...).
    """

    index: int
    obs: np.ndarray
    actions: np.ndarray
    expert_actions: np.ndarray
    noise: np.ndarray
    rewards: Dict[str, np.ndarray]
    terminated: np.ndarray
    truncated: np.ndarray
    states: Dict[str, np.ndarray]
    obs_with_final: Optional[np.ndarray]
    record: dict = field(repr=False)

    def __len__(self) -> int:
        """The number of steps T."""
        return len(self.obs)

    def __repr__(self) -> str:
        """Counts and shapes, not the numbers (a notebook shows this)."""
        ending = "terminated" if self.terminated.any() else (
            "truncated" if self.truncated.any() else "open")
        return (f"Episode(index={self.index}, steps={len(self)}, "
                f"obs={self.obs.shape}, actions={self.actions.shape}, "
                f"return={self.ret:.4g}, {ending})")

    @property
    def ret(self) -> float:
        """The episode's return, as its ``/episode`` message states it."""
        return float(self.record["return"])


@dataclass
class Recording:
    """A causil recording read back.

    Attributes:
        path: the file it was read from.
        info: the recording info (the ``causil`` metadata's ``info`` JSON) as a dict.
        episodes: the episodes, in order (at least one).
    """

    path: str
    info: dict
    episodes: List[Episode]

    @property
    def steps(self) -> int:
        """The number of steps over all episodes."""
        return sum(len(e) for e in self.episodes)

    @property
    def observation_space(self):
        """The observations' ``gymnasium.spaces.Box`` (needs gymnasium)."""
        from .export import observation_space

        return observation_space(self)

    @property
    def action_space(self):
        """The actions' ``gymnasium.spaces.Box``, the recording's action box (needs
        gymnasium)."""
        from .export import action_space

        return action_space(self)

    def __repr__(self) -> str:
        """Counts and the recording's setting, not the numbers (a notebook shows this)."""
        info = self.info
        noise = info.get("noise", {})
        return (f"Recording({self.path!r}, env={info.get('env')!r}, "
                f"episodes={len(self.episodes)}, steps={self.steps}, "
                f"obs_dim={info.get('obs_dim')}, act_dim={info.get('act_dim')}, "
                f"sigma={noise.get('sigma')}, seed={info.get('seed')})")


def load_recording(path) -> Recording:
    """Reads a causil MCAP recording into numpy arrays.

    Checks, as causil does: that the file is a regular file of at most 16 GiB, every CRC,
    that no chunk decompresses to more than 64 MiB and no message is over 1 MiB, the
    format version, that every number is finite and within float32's range, that every
    episode is complete (steps and states numbered t = 0 .. T-1, at most the info's
    ``max_steps``, closed by its ``/episode`` message), that every length matches the
    info's ``obs_dim`` and ``act_dim`` and that the state sizes do not change. Any problem
    (a FIFO, a directory or a missing file included) raises ValueError naming the file.
    """
    path = str(path)
    check_input(path, MAX_FILE_BYTES, "a recording")
    try:
        return _read(path)
    except _Problem as e:
        raise ValueError(f"{path}: {e}") from None
    except (KeyError, TypeError, ValueError) as e:
        # A message without a field, or of the wrong type, or JSON that does not parse.
        raise ValueError(f"{path}: malformed causil recording ({type(e).__name__}: {e})") from e


class _Problem(Exception):
    """A problem with the file, turned into a ValueError naming it by load_recording."""


def _constant(text: str):
    """JSON's non-standard NaN and Infinity, which causil never writes."""
    raise _Problem(f"a message holds {text}, not a finite number")


def _decode(data):
    """A message's JSON; NaN and Infinity are refused (numbers beyond float32, such as
    1e999, by :func:`_finite` on the arrays)."""
    return json.loads(data, parse_constant=_constant)


def _finite(values: np.ndarray, name: str, k: int) -> np.ndarray:
    """``values``, if every number is finite and within float32's range (as causil
    requires of what it records)."""
    if not (np.abs(values) <= F32_MAX).all():
        raise _Problem(
            f"episode {k}: {name} holds a number that is not finite or beyond float32's range"
        )
    return values


def _chunk_records(chunk: Chunk):
    """The records inside a chunk, decompressed to at most MAX_CHUNK_BYTES and checked
    against its CRC."""
    if chunk.uncompressed_size > MAX_CHUNK_BYTES:
        raise _Problem(
            f"a chunk claims {chunk.uncompressed_size} bytes decompressed, more than the "
            f"limit {MAX_CHUNK_BYTES}"
        )
    if chunk.compression == "zstd":
        reader = zstandard.ZstdDecompressor().stream_reader(BytesIO(chunk.data))
        data = reader.read(chunk.uncompressed_size + 1)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise _Problem(f"a chunk is compressed with {chunk.compression!r}, not zstd")
    if len(data) != chunk.uncompressed_size:
        raise _Problem(
            f"a chunk decompresses to {'more than ' if len(data) > chunk.uncompressed_size else ''}"
            f"{len(data)} bytes, not the {chunk.uncompressed_size} it claims"
        )
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _Problem("a chunk's CRC does not match its data (the file is corrupt)")
    stream = ReadDataStream(BytesIO(data))
    while stream.count < len(data):
        opcode = stream.read1()
        length = stream.read8()
        if length > len(data) - stream.count:
            raise _Problem("a record inside a chunk runs past the chunk's end")
        if opcode == Opcode.CHANNEL:
            yield Channel.read(stream)
        elif opcode == Opcode.MESSAGE:
            if length > MAX_MESSAGE_BYTES:
                raise _Problem(f"a message of {length} bytes is over the limit {MAX_MESSAGE_BYTES}")
            yield Message.read(stream, length)
        else:
            stream.read(length)


def _read(path) -> Recording:
    """load_recording without the path in its errors."""
    metadata = {}
    channels = {}
    messages = {STEP_TOPIC: [], STATE_TOPIC: [], EPISODE_TOPIC: []}
    with open(path, "rb") as f:
        try:
            stream = StreamReader(
                f, emit_chunks=True, validate_crcs=True, record_size_limit=MAX_CHUNK_BYTES
            )
            for record in stream.records:
                inner = _chunk_records(record) if isinstance(record, Chunk) else [record]
                for r in inner:
                    if isinstance(r, Metadata):
                        metadata[r.name] = r.metadata
                    elif isinstance(r, Channel):
                        channels[r.id] = r.topic
                    elif isinstance(r, Message):
                        if len(r.data) > MAX_MESSAGE_BYTES:
                            raise _Problem(
                                f"a message of {len(r.data)} bytes is over the limit "
                                f"{MAX_MESSAGE_BYTES}"
                            )
                        topic = channels.get(r.channel_id)
                        if topic is None:
                            raise _Problem(f"a message on the undeclared channel {r.channel_id}")
                        if topic in messages:
                            messages[topic].append(r.data)
        except _Problem:
            raise
        except Exception as e:  # the mcap package's errors have no common base class
            raise _Problem(f"not a readable MCAP file ({type(e).__name__}: {e})") from e
    info_json = metadata.get(METADATA_NAME, {}).get(INFO_KEY)
    if info_json is None:
        raise _Problem(
            f"no {METADATA_NAME!r} metadata with an {INFO_KEY!r} entry: not a causil recording"
        )
    info = _decode(info_json)
    version = info.get("format_version")
    if version not in SUPPORTED_FORMAT_VERSIONS:
        raise _Problem(
            f"recording format version {version} is not supported "
            f"(this reader reads {SUPPORTED_FORMAT_VERSIONS})"
        )
    obs_dim, act_dim = info["obs_dim"], info["act_dim"]
    max_steps = info["max_steps"]
    decoded = {topic: [_decode(d) for d in data] for topic, data in messages.items()}

    # Indexed by (episode, t), so that the order of the messages in the file does not
    # matter (a step and its state share a log time).
    steps = _by_number(decoded[STEP_TOPIC], STEP_TOPIC)
    states = _by_number(decoded[STATE_TOPIC], STATE_TOPIC)
    records = sorted(decoded[EPISODE_TOPIC], key=lambda r: r["episode"])
    if not records:
        raise _Problem("the recording holds no episodes")
    if [r["episode"] for r in records] != list(range(len(records))):
        raise _Problem(
            f"the {EPISODE_TOPIC} messages are numbered "
            f"{[r['episode'] for r in records]}, not 0, 1, 2, ..."
        )

    episodes = []
    used = 0
    for record in records:
        k, n = record["episode"], record["steps"]
        if not isinstance(n, int) or n < 1:
            raise _Problem(f"episode {k} has no steps")
        if n > max_steps:
            raise _Problem(f"episode {k} has {n} steps, more than the step limit {max_steps}")
        missing = [t for t in range(n) if (k, t) not in steps or (k, t) not in states]
        if missing:
            raise _Problem(
                f"episode {k} has {n} steps, but step {missing[0]} lacks its "
                f"{STEP_TOPIC} or {STATE_TOPIC} message"
            )
        ep_steps = [steps[(k, t)] for t in range(n)]
        ep_states = [states[(k, t)] for t in range(n)]
        used += n
        episode = _episode(record, ep_steps, ep_states, obs_dim, act_dim)
        if episodes:
            _check_state_sizes(episodes[0], episode)
        episodes.append(episode)
    if used != len(steps) or used != len(states):
        raise _Problem(
            f"{len(steps)} {STEP_TOPIC} and {len(states)} {STATE_TOPIC} messages, but the "
            f"{EPISODE_TOPIC} messages account for {used} steps (an episode never closed?)"
        )
    return Recording(path=path, info=info, episodes=episodes)


def _by_number(messages, topic):
    """The messages of a topic keyed by (episode, t); a repeated key is an error."""
    out = {}
    for m in messages:
        key = (m["episode"], m["t"])
        if key in out:
            raise _Problem(f"two {topic} messages for episode {key[0]} step {key[1]}")
        out[key] = m
    return out


def _rows(values, width, name, k):
    """Stacks per-step lists into a (T, width) float64 array, checking every length."""
    for t, v in enumerate(values):
        if len(v) != width:
            raise _Problem(
                f"episode {k} step {t}: {name} has {len(v)} numbers, expected {width}"
            )
    return _finite(np.array(values, dtype=np.float64).reshape(len(values), width), name, k)


def _episode(record, steps, states, obs_dim, act_dim) -> Episode:
    """Builds one episode from its ``/episode`` message and its step and state messages."""
    k = record["episode"]
    arrays = {
        name: _rows([s[key] for s in steps], width, key, k)
        for name, key, width in (
            ("obs", "obs", obs_dim),
            ("actions", "action", act_dim),
            ("expert_actions", "expert_action", act_dim),
            ("noise", "noise", act_dim),
        )
    }
    terms = list(steps[0]["reward"])
    for t, s in enumerate(steps):
        if list(s["reward"]) != terms:
            raise _Problem(
                f"episode {k} step {t}: reward terms {list(s['reward'])}, not {terms} as at "
                "step 0"
            )
    rewards = {
        term: _finite(
            np.array([s["reward"][term] for s in steps], dtype=np.float64), f"reward {term}", k
        )
        for term in terms
    }
    terminated = np.array([s["terminated"] for s in steps], dtype=bool)
    truncated = np.array([s["truncated"] for s in steps], dtype=bool)
    done = terminated | truncated
    if not done[-1] or done[:-1].any():
        raise _Problem(
            f"episode {k}: the done flags (terminated or truncated) must be set on the "
            "last step and only there"
        )

    state_arrays = {
        "time": _finite(np.array([s["time"] for s in states], dtype=np.float64), "time", k)
    }
    for name in STATE_FIELDS[1:]:
        width = len(states[0][name])
        state_arrays[name] = _rows([s[name] for s in states], width, name, k)
    if state_arrays["ctrl"].shape[1] != act_dim:
        raise _Problem(
            f"episode {k}: the state has {state_arrays['ctrl'].shape[1]} ctrl numbers, "
            f"expected act_dim {act_dim}"
        )

    obs_with_final = None
    final = record.get("final_obs")
    if final is not None:
        if len(final) != obs_dim:
            raise _Problem(
                f"episode {k}: final_obs has {len(final)} numbers, expected {obs_dim}"
            )
        final = _finite(np.array(final, dtype=np.float64), "final_obs", k)
        obs_with_final = np.vstack([arrays["obs"], final])

    return Episode(
        index=k,
        rewards=rewards,
        terminated=terminated,
        truncated=truncated,
        states=state_arrays,
        obs_with_final=obs_with_final,
        record=record,
        **arrays,
    )


def _check_state_sizes(first: Episode, episode: Episode):
    """The state sizes (nq, nv, na, nu) are those of the first episode."""
    for name in STATE_FIELDS[1:]:
        a, b = first.states[name].shape[1], episode.states[name].shape[1]
        if a != b:
            raise _Problem(
                f"episode {episode.index}: {name} has {b} numbers, but {a} in episode 0"
            )


def to_transitions(recording: Recording, expert_actions: bool = False) -> dict:
    """The recording as flat transitions, one row per step over all episodes.

    This is the layout of the ``imitation`` library's ``Transitions``:
    ``imitation.data.types.Transitions(**t, infos=...)`` takes it. ``dones`` marks each
    episode's end, whether it terminated or was truncated at the step limit (the layout
    has one flag): where the difference matters (bootstrapping a value), use
    :func:`causil_py.to_trajectories` (``terminal``) or :func:`causil_py.to_minari`.

    Args:
        recording: from :func:`load_recording`.
        expert_actions: label the transitions with the expert's clean actions instead of
            the executed (noisy) ones.

    Returns:
        ``obs`` (N, obs_dim), ``acts`` (N, act_dim), ``next_obs`` (N, obs_dim) float64
        and ``dones`` (N,) bool, with N the number of steps. ``next_obs`` is the next
        step's observation within the episode and, on an episode's last step, the
        observation after it (the ``/episode`` message's ``final_obs``); ``dones`` is
        True on each episode's last step.

    Raises:
        ValueError: the recording has no final observations (made by a causil that did
            not write ``final_obs``), so the last ``next_obs`` of an episode is unknown.
    """
    if any(e.obs_with_final is None for e in recording.episodes):
        raise ValueError(
            f"{recording.path}: the recording has no final observations (its /episode "
            "messages lack final_obs), so the next_obs of each episode's last step is "
            "unknown; record it again with a causil that writes final_obs"
        )
    eps = recording.episodes
    dones = [np.zeros(len(e), dtype=bool) for e in eps]
    for d in dones:
        d[-1] = True
    return {
        "obs": np.concatenate([e.obs for e in eps]),
        "acts": np.concatenate([e.expert_actions if expert_actions else e.actions for e in eps]),
        "next_obs": np.concatenate([e.obs_with_final[1:] for e in eps]),
        "dones": np.concatenate(dones),
    }
