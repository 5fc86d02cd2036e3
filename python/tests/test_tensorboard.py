"""`--tensorboard DIR` writes event files that TensorBoard's own reader loads, holding every
curve of the JSON-lines log (each row's numbers as `<stage>/<name>` at its step)."""

import json
import os
import shutil
import tempfile
import unittest

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from test_causil_py import causil

# The fields of a log row that are not curves (the axis, counters and clocks), as
# causil's `logs::NOT_CURVES`.
NOT_CURVES = {"step", "episode", "updates", "elapsed_s", "candidate_epochs"}


class TestTensorboard(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.mkdtemp(prefix="causil_tb_")
        run = lambda *args: causil(*args, cwd=cls.tmp)  # noqa: E731
        run("record", "--env", "lqg", "--episodes", "20", "-o", "x.mcap")
        # A short budget (for time): DoubIL logs two stages.
        run("train", "--algo", "doubil", "--data", "x.mcap", "-o", "p.policy",
            "--steps", "300", "--tensorboard", "tb")
        with open(os.path.join(cls.tmp, "p.policy.log.jsonl")) as f:
            cls.rows = [json.loads(line) for line in f if line.strip()]
        cls.acc = EventAccumulator(os.path.join(cls.tmp, "tb"))
        cls.acc.Reload()

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.tmp, ignore_errors=True)

    def expected(self):
        """`{tag: [(step, value)]}` from the JSON log."""
        curves = {}
        for row in self.rows:
            for name, value in row.items():
                if name in NOT_CURVES or not isinstance(value, (int, float)):
                    continue
                curves.setdefault(f"{row['stage']}/{name}", []).append((row["step"], value))
        return curves

    def test_every_curve_of_the_log_is_a_scalar_with_its_steps_and_values(self):
        expected = self.expected()
        self.assertIn("doubil-stage1/val_objective", expected)
        self.assertIn("doubil-stage2/val_bc_mse", expected)
        self.assertEqual(sorted(self.acc.Tags()["scalars"]), sorted(expected))
        for tag, points in expected.items():
            events = self.acc.Scalars(tag)
            self.assertEqual([e.step for e in events], [s for s, _ in points], tag)
            for e, (_, value) in zip(events, points):
                # Scalars are float32.
                self.assertAlmostEqual(e.value, value, delta=1e-6 * max(1.0, abs(value)))

    def test_the_wall_times_are_the_runs(self):
        events = self.acc.Scalars("doubil-stage1/val_objective")
        times = [e.wall_time for e in events]
        self.assertEqual(times, sorted(times))
        self.assertLess(times[-1] - times[0], 600)


if __name__ == "__main__":
    unittest.main()
