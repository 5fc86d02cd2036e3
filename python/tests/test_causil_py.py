"""Tests of causil_py against files written by the causil binary.

The binary is taken from $CAUSIL_BIN (default: the project's target/release/causil). For each of
LQG and half-cheetah, in a temporary directory: a small recording is made, a BC policy is
trained on it, and what causil says about them (``inspect --json``, ``eval --json``,
``env info --json``) is compared with what causil_py reads and computes.

Run from the project root: PYTHONPATH=python python3 -m unittest discover -s python/tests -v
"""

import json
import math
import os
import shutil
import signal
import struct
import subprocess
import tempfile
import unittest
from pathlib import Path

import numpy as np
import zstandard
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from causil_py import load_policy, load_recording, to_transitions

CAUSIL_BIN = os.environ.get(
    "CAUSIL_BIN",
    os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "target", "release", "causil"),
)
REPO = Path(__file__).resolve().parents[2]
def causil(*args, cwd):
    """Runs the causil binary; returns its stdout."""
    if not os.path.exists(CAUSIL_BIN):
        raise RuntimeError(f"no causil binary at {CAUSIL_BIN} (set CAUSIL_BIN)")
    done = subprocess.run(
        [CAUSIL_BIN, *args], cwd=cwd, capture_output=True, text=True, timeout=600
    )
    if done.returncode != 0:
        raise RuntimeError(f"causil {' '.join(args)} failed ({done.returncode}):\n{done.stderr}")
    return done.stdout


def rewrite(src, dst, edit_info=None, edit_episode=None, edit_step=None, compression=None):
    """Copies a recording with Python's mcap writer, editing the info dict and the
    ``/episode`` and ``/step`` messages (``edit_episode(message_dict)`` changes it in
    place), its chunks compressed with ``compression`` (default: zstd)."""
    with open(src, "rb") as f:
        reader = make_reader(f)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        messages = list(reader.iter_messages(log_time_order=False))
    if edit_info is not None:
        info = json.loads(metadata["causil"]["info"])
        edit_info(info)
        metadata["causil"]["info"] = json.dumps(info)
    with open(dst, "wb") as f:
        writer = Writer(f) if compression is None else Writer(f, compression=compression)
        writer.start(profile="", library="causil_py tests")
        for name, entries in metadata.items():
            writer.add_metadata(name, entries)
        channels = {}
        for schema, channel, message in messages:
            if channel.id not in channels:
                sid = writer.register_schema(schema.name, schema.encoding, schema.data)
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, sid
                )
            data = message.data
            edit = {"/episode": edit_episode, "/step": edit_step}.get(channel.topic)
            if edit is not None:
                record = json.loads(data)
                edit(record)
                data = json.dumps(record).encode()
            writer.add_message(
                channels[channel.id], message.log_time, data, message.publish_time,
                message.sequence,
            )
        writer.finish()


class _Checks:
    """The checks, run for each environment by the subclasses below."""

    env = None
    episodes = None

    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.mkdtemp(prefix=f"causil_py_{cls.env}_")
        run = lambda *args: causil(*args, cwd=cls.tmp)  # noqa: E731
        run("record", "--env", cls.env, "--episodes", str(cls.episodes), "-o", "x.mcap")
        run("train", "--algo", "bc", "--data", "x.mcap", "-o", "p.policy", "--steps", "200")
        cls.mcap = os.path.join(cls.tmp, "x.mcap")
        cls.policy_path = os.path.join(cls.tmp, "p.policy")
        cls.inspect = json.loads(run("inspect", "x.mcap", "--json"))
        cls.eval = json.loads(run(
            "eval", "--policy", "p.policy", "--test", "x.mcap", "--noise", "none",
            "--episodes", "1", "--json",
        ))
        cls.env_info = json.loads(run("env", "info", "--env", cls.env, "--json"))
        cls.rec = load_recording(cls.mcap)
        cls.has_final = all(e.obs_with_final is not None for e in cls.rec.episodes)

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.tmp, ignore_errors=True)

    # --- recordings ---

    def test_info(self):
        info = self.rec.info
        self.assertEqual(info["env"], self.env)
        self.assertEqual(info["obs_dim"], self.env_info["obs_dim"])
        self.assertEqual(info["act_dim"], self.env_info["act_dim"])
        for key in ("model_hash", "expert", "seed", "noise"):
            self.assertEqual(info[key], self.inspect[key], key)

    def test_matches_inspect(self):
        eps = self.rec.episodes
        self.assertEqual(len(eps), self.inspect["episodes"])
        self.assertEqual(len(eps), self.episodes)
        self.assertEqual(self.rec.steps, self.inspect["steps"])
        self.assertEqual(sum(bool(e.terminated[-1]) for e in eps), self.inspect["terminated"])
        returns = np.array([e.ret for e in eps])
        stats = self.inspect["return"]
        # causil's std is the population one (divided by n).
        for key, value in (("mean", returns.mean()), ("std", returns.std()),
                           ("min", returns.min()), ("max", returns.max())):
            self.assertTrue(math.isclose(value, stats[key], rel_tol=1e-9, abs_tol=1e-9),
                            f"return {key}: {value} vs {stats[key]}")
        for term, mean in self.inspect["reward_means"].items():
            ours = np.mean([e.rewards[term].sum() for e in eps])
            self.assertTrue(math.isclose(ours, mean, rel_tol=1e-9, abs_tol=1e-9), term)

    def test_reward_sums_equal_episode_returns(self):
        for e in self.rec.episodes:
            self.assertEqual(len(e), e.record["steps"])
            self.assertTrue(math.isclose(e.rewards["total"].sum(), e.ret, rel_tol=1e-9,
                                         abs_tol=1e-9), f"episode {e.index}")
            for term, total in e.record["reward"].items():
                self.assertTrue(math.isclose(e.rewards[term].sum(), total, rel_tol=1e-9,
                                             abs_tol=1e-9), f"episode {e.index} {term}")
            terms = e.rewards["forward"] + e.rewards["control"] + e.rewards["contact"] \
                + e.rewards["healthy"]
            np.testing.assert_array_equal(terms, e.rewards["total"])

    def test_shapes_and_flags(self):
        obs_dim, act_dim = self.rec.info["obs_dim"], self.rec.info["act_dim"]
        for k, e in enumerate(self.rec.episodes):
            T = len(e)
            self.assertEqual(e.index, k)
            self.assertEqual(e.obs.shape, (T, obs_dim))
            for a in (e.actions, e.expert_actions, e.noise):
                self.assertEqual(a.shape, (T, act_dim))
                self.assertEqual(a.dtype, np.float64)
            np.testing.assert_allclose(e.actions - e.expert_actions, e.noise, atol=1e-9)
            self.assertEqual(sorted(e.rewards),
                             ["contact", "control", "forward", "healthy", "total"])
            self.assertTrue(all(r.shape == (T,) for r in e.rewards.values()))
            self.assertEqual(e.terminated.dtype, bool)
            self.assertEqual(e.truncated.shape, (T,))
            done = e.terminated | e.truncated
            self.assertTrue(done[-1] and not done[:-1].any())
            self.assertEqual(bool(e.terminated[-1]), e.record["terminated"])
            if not e.terminated[-1]:
                self.assertEqual(T, self.rec.info["max_steps"])
            s = e.states
            self.assertEqual(s["time"].shape, (T,))
            np.testing.assert_allclose(s["time"], np.arange(T) * self.rec.info["dt"],
                                       atol=1e-9)
            for name in ("qpos", "qvel", "act", "ctrl", "qacc_warmstart"):
                self.assertEqual(s[name].shape[0], T, name)
            self.assertEqual(s["ctrl"].shape[1], act_dim)
            self.assertEqual(s["qvel"].shape, s["qacc_warmstart"].shape)

    def test_reprs_are_short_and_say_what_is_held(self):
        text = repr(self.rec)
        self.assertLess(len(text), 300, text)
        for part in (f"episodes={len(self.rec.episodes)}", f"steps={self.rec.steps}",
                     f"env={self.env!r}"):
            self.assertIn(part, text)
        e = self.rec.episodes[0]
        text = repr(e)
        self.assertLess(len(text), 200, text)
        self.assertIn(f"steps={len(e)}", text)
        self.assertIn(str(e.obs.shape), text)
        text = repr(load_policy(self.policy_path))
        self.assertLess(len(text), 200, text)
        self.assertIn("algo='bc'", text)

    def test_obs_with_final(self):
        if not self.has_final:
            self.skipTest("the recordings causil writes have no final_obs yet")
        for e in self.rec.episodes:
            T = len(e)
            self.assertEqual(e.obs_with_final.shape, (T + 1, self.rec.info["obs_dim"]))
            np.testing.assert_array_equal(e.obs_with_final[:T], e.obs)
            np.testing.assert_array_equal(e.obs_with_final[T], e.record["final_obs"])
            self.check_final_obs(e)

    def check_final_obs(self, episode):
        """Checks the observation after the last step against the environment."""
        raise NotImplementedError

    def test_transitions(self):
        if not self.has_final:
            with self.assertRaisesRegex(ValueError, "no final observations") as caught:
                to_transitions(self.rec)
            self.assertIn(self.mcap, str(caught.exception))
            return
        self.check_transitions(self.rec)

    def test_transitions_with_final_obs_added(self):
        """to_transitions on a copy of the recording given final_obs messages (the LQG
        one computed from the dynamics), whether or not causil writes them yet."""
        finals = {e.index: self.final_obs_of(e) for e in self.rec.episodes}

        def add(record):
            record["final_obs"] = list(map(float, finals[record["episode"]]))

        path = os.path.join(self.tmp, "with_final.mcap")
        rewrite(self.mcap, path, edit_episode=add)
        rec = load_recording(path)
        for e in rec.episodes:
            np.testing.assert_array_equal(e.obs_with_final[-1], finals[e.index])
        self.check_transitions(rec)

    def final_obs_of(self, episode):
        """A final observation for a synthetic copy: any row that is not a real obs."""
        return episode.obs[-1] + 1.0

    def check_transitions(self, rec):
        t = to_transitions(rec)
        n, obs_dim, act_dim = rec.steps, rec.info["obs_dim"], rec.info["act_dim"]
        self.assertEqual(sorted(t), ["acts", "dones", "next_obs", "obs"])
        self.assertEqual(t["obs"].shape, (n, obs_dim))
        self.assertEqual(t["next_obs"].shape, (n, obs_dim))
        self.assertEqual(t["acts"].shape, (n, act_dim))
        self.assertEqual(t["dones"].shape, (n,))
        self.assertEqual(t["dones"].dtype, bool)
        ends = np.cumsum([len(e) for e in rec.episodes]) - 1
        np.testing.assert_array_equal(np.flatnonzero(t["dones"]), ends)
        start = 0
        for e in rec.episodes:
            T = len(e)
            np.testing.assert_array_equal(t["obs"][start:start + T], e.obs)
            np.testing.assert_array_equal(t["acts"][start:start + T], e.actions)
            np.testing.assert_array_equal(t["next_obs"][start:start + T - 1], e.obs[1:])
            np.testing.assert_array_equal(t["next_obs"][start + T - 1], e.obs_with_final[-1])
            start += T
        clean = to_transitions(rec, expert_actions=True)
        np.testing.assert_array_equal(
            clean["acts"], np.concatenate([e.expert_actions for e in rec.episodes]))

    def test_recording_without_final_obs(self):
        """A recording made before final_obs was stored: obs_with_final is None and
        to_transitions refuses, naming the file."""
        path = os.path.join(self.tmp, "no_final.mcap")

        def strip(record):
            record.pop("final_obs", None)

        rewrite(self.mcap, path, edit_episode=strip)
        rec = load_recording(path)
        self.assertTrue(all(e.obs_with_final is None for e in rec.episodes))
        np.testing.assert_array_equal(rec.episodes[0].obs, self.rec.episodes[0].obs)
        with self.assertRaisesRegex(ValueError, "no final observations") as caught:
            to_transitions(rec)
        self.assertIn(path, str(caught.exception))

    def test_length_mismatch_is_an_error_naming_the_file(self):
        path = os.path.join(self.tmp, "wrong_dim.mcap")

        def widen(info):
            info["obs_dim"] += 1

        rewrite(self.mcap, path, edit_info=widen)
        with self.assertRaisesRegex(ValueError, "obs has") as caught:
            load_recording(path)
        self.assertIn(path, str(caught.exception))

        path = os.path.join(self.tmp, "wrong_final.mcap")

        def short_final(record):
            record["final_obs"] = [0.0]

        rewrite(self.mcap, path, edit_episode=short_final)
        with self.assertRaisesRegex(ValueError, "final_obs has 1 numbers") as caught:
            load_recording(path)
        self.assertIn(path, str(caught.exception))

    def test_truncated_file_is_an_error_naming_the_file(self):
        path = os.path.join(self.tmp, "cut.mcap")
        with open(self.mcap, "rb") as f:
            data = f.read()
        with open(path, "wb") as f:
            f.write(data[: len(data) // 2])
        with self.assertRaises(ValueError) as caught:
            load_recording(path)
        self.assertIn(path, str(caught.exception))
        with self.assertRaises(ValueError) as caught:
            load_policy(self.mcap)
        self.assertIn(self.mcap, str(caught.exception))

    # --- policies ---

    def test_policy_meta_and_shapes(self):
        policy = load_policy(self.policy_path)
        self.assertEqual(policy.meta["algo"], "bc")
        self.assertEqual(policy.meta["env"], self.env)
        obs = self.rec.episodes[0].obs
        batch = policy(obs)
        self.assertEqual(batch.shape, (len(obs), self.rec.info["act_dim"]))
        self.assertEqual(batch.dtype, np.float64)
        single = policy(obs[3])
        self.assertEqual(single.shape, (self.rec.info["act_dim"],))
        np.testing.assert_allclose(single, batch[3], rtol=1e-5, atol=1e-6)
        with self.assertRaises(ValueError):
            policy(obs[:, :-1])
        with self.assertRaisesRegex(ValueError, "non-finite"):
            policy(np.full(self.rec.info["obs_dim"], np.inf))

    def test_action_error_matches_causil_eval(self):
        policy = load_policy(self.policy_path)
        obs = np.concatenate([e.obs for e in self.rec.episodes])
        expert = np.concatenate([e.expert_actions for e in self.rec.episodes])
        actions = policy(obs)
        low, high = np.array(self.env_info["act_low"]), np.array(self.env_info["act_high"])
        raw = ((actions - expert) ** 2).sum(axis=1).mean()
        clamped = ((np.clip(actions, low, high) - expert) ** 2).sum(axis=1).mean()
        [reported] = self.eval["action_error"]
        self.assertEqual(reported["steps"], len(obs))
        for name, ours, theirs in (("raw", raw, reported["mse"]),
                                   ("clamped", clamped, reported["mse_clamped"])):
            rel = abs(ours - theirs) / abs(theirs)
            print(f"\n{self.env} action error {name}: python {float(ours)!r}, "
                  f"causil {theirs!r}, "
                  f"relative difference {rel:.3g}", end=" ")
            self.assertLess(rel, 1e-5, name)


class TestLqg(_Checks, unittest.TestCase):
    env = "lqg"
    episodes = 3

    def lqg_next(self, obs, action):
        """x' = A x + B a, the LQG system of causil's src/env/lqg.rs."""
        dt = self.rec.info["dt"]
        A = np.array([[1.0, dt], [0.0, 1.0]])
        B = np.array([0.5 * dt * dt, dt])
        return A @ obs + B * np.clip(action[0], -1e6, 1e6)

    def test_dynamics_of_the_recorded_steps(self):
        """The check used on final_obs holds on every recorded step."""
        for e in self.rec.episodes:
            for t in range(len(e) - 1):
                np.testing.assert_allclose(e.obs[t + 1], self.lqg_next(e.obs[t], e.actions[t]),
                                           rtol=1e-12, atol=1e-12)

    def check_final_obs(self, episode):
        np.testing.assert_allclose(
            episode.obs_with_final[-1], self.lqg_next(episode.obs[-1], episode.actions[-1]),
            rtol=1e-12, atol=1e-12)

    def final_obs_of(self, episode):
        return self.lqg_next(episode.obs[-1], episode.actions[-1])


class TestHalfCheetah(_Checks, unittest.TestCase):
    env = "half-cheetah"
    episodes = 2

    def check_final_obs(self, episode):
        # The observation is qpos[1:] and qvel; the final one is a continuation of the
        # episode: no farther from the last obs than the largest step within it, doubled.
        final = episode.obs_with_final[-1]
        self.assertTrue(np.isfinite(final).all())
        steps = np.abs(np.diff(episode.obs, axis=0)).max(axis=0)
        self.assertTrue((np.abs(final - episode.obs[-1]) <= 2 * steps + 1e-9).all())

    def test_observation_is_the_state(self):
        """obs = (qpos[1:], qvel) of the state recorded before the step."""
        for e in self.rec.episodes:
            np.testing.assert_array_equal(
                e.obs, np.hstack([e.states["qpos"][:, 1:], e.states["qvel"]]))

    def test_expert_policy_reproduces_expert_actions(self):
        """The shipped SAC expert (tanh output, action scale) gives the recorded
        expert_action on every recorded observation."""
        expert = REPO / self.rec.info["expert"]
        if not expert.exists():
            self.skipTest(f"no expert at {expert}")
        policy = load_policy(expert)
        self.assertEqual(policy.output, "tanh")
        self.assertIsNotNone(policy.act_scale)
        obs = np.concatenate([e.obs for e in self.rec.episodes])
        recorded = np.concatenate([e.expert_actions for e in self.rec.episodes])
        np.testing.assert_allclose(policy(obs), recorded, atol=1e-4)


def raw_mcap(chunk_data, uncompressed_size, compression="zstd"):
    """An MCAP file of a header, one chunk of ``chunk_data`` claiming
    ``uncompressed_size`` bytes, and a footer: what a damaged or hostile writer makes."""
    def record(opcode, body):
        return bytes([opcode]) + struct.pack("<Q", len(body)) + body

    def string(text):
        return struct.pack("<I", len(text)) + text.encode()

    magic = b"\x89MCAP0\r\n"
    header = record(0x01, string("") + string("hostile"))
    chunk = record(0x06, struct.pack("<QQQI", 0, 0, uncompressed_size, 0) + string(compression)
                   + struct.pack("<Q", len(chunk_data)) + chunk_data)
    footer = record(0x02, struct.pack("<QQI", 0, 0, 0))
    return magic + header + chunk + footer + magic


class TestHostileFiles(unittest.TestCase):
    """Files that causil refuses are refused here too, with a ValueError naming them,
    without blocking or allocating without bound."""

    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.mkdtemp(prefix="causil_py_hostile_")
        causil("record", "--env", "lqg", "--episodes", "2", "-o", "x.mcap", cwd=cls.tmp)
        causil("train", "--algo", "bc", "--data", "x.mcap", "-o", "p.policy", "--steps", "20",
               "--hidden", "8", cwd=cls.tmp)
        cls.mcap = os.path.join(cls.tmp, "x.mcap")
        cls.policy_path = os.path.join(cls.tmp, "p.policy")

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.tmp, ignore_errors=True)

    def path(self, name):
        return os.path.join(self.tmp, name)

    def assertRefused(self, load, path, pattern):
        """``load(path)`` raises a ValueError naming ``path`` and matching ``pattern``,
        within 20 s (a FIFO would block forever, a bomb take minutes)."""
        signal.signal(signal.SIGALRM, lambda *_: (_ for _ in ()).throw(TimeoutError(path)))
        signal.alarm(20)
        try:
            with self.assertRaisesRegex(ValueError, pattern) as caught:
                load(path)
        finally:
            signal.alarm(0)
        self.assertIn(path, str(caught.exception))

    def test_a_digit_flipped_inside_a_chunk_is_refused_by_its_crc(self):
        plain = self.path("plain.mcap")
        rewrite(self.mcap, plain, compression=CompressionType.NONE)
        self.assertEqual(len(load_recording(plain).episodes), 2)
        data = bytearray(Path(plain).read_bytes())
        at = data.index(b'"obs":[') + len(b'"obs":[')
        while not chr(data[at]).isdigit():
            at += 1
        data[at] = ord("9") if data[at] != ord("9") else ord("8")
        flipped = self.path("flipped.mcap")
        Path(flipped).write_bytes(bytes(data))
        self.assertRefused(load_recording, flipped, "CRC")

    def test_nan_in_a_step_is_refused(self):
        path = self.path("nan.mcap")

        def poison(step):
            if step["t"] == 3:
                step["obs"][0] = float("nan")

        rewrite(self.mcap, path, edit_step=poison)
        self.assertRefused(load_recording, path, "NaN, not a finite number")

        def huge(step):
            if step["t"] == 3:
                step["action"][0] = 1e300

        rewrite(self.mcap, path, edit_step=huge)
        self.assertRefused(load_recording, path, "beyond float32")

    def test_a_decompression_bomb_and_huge_counts_are_refused_without_allocating(self):
        bomb = zstandard.ZstdCompressor().compress(b"\0" * (256 << 20))
        self.assertLess(len(bomb), 100_000)
        path = self.path("bomb.mcap")
        Path(path).write_bytes(raw_mcap(bomb, 100))
        self.assertRefused(load_recording, path, "decompresses to more than")
        Path(path).write_bytes(raw_mcap(bomb, 10**12))
        self.assertRefused(load_recording, path, "claims 1000000000000 bytes")

        def endless(record):
            record["steps"] = 10**15

        rewrite(self.mcap, path, edit_episode=endless)
        self.assertRefused(load_recording, path, "more than the step limit")

    def test_fifos_directories_and_tiny_files_are_refused_with_value_errors(self):
        fifo = self.path("fifo")
        os.mkfifo(fifo)
        tiny = self.path("tiny")
        Path(tiny).write_bytes(b"\x89MCAP0\r\n")
        for load in (load_recording, load_policy):
            self.assertRefused(load, fifo, "a FIFO, not a regular file")
            self.assertRefused(load, self.tmp, "a directory, not a regular file")
            self.assertRefused(load, tiny, "not a readable")
            self.assertRefused(load, self.path("absent"), "No such file")


if __name__ == "__main__":
    unittest.main()
