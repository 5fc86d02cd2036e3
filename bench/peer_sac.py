"""The peer of `causil expert bench --peer`: Stable-Baselines3's SAC on Gymnasium's MuJoCo
robot, timed.

What it measures: env steps per second (time.perf_counter) of SB3's SAC with the settings
causil's SAC defaults to (and SB3's zoo uses for these robots: lr 3e-4, batch 256, buffer
1M, gamma 0.99, tau 0.005, 256x256 networks, automatic temperature, one gradient step per
env step), on T torch threads: W random warm-up steps (SB3's `learning_starts`, no
gradient step, not timed), then N timed env steps, each with one gradient step.

Usage (the interpreter of the peer's environment: Debian's python3-torch, the libtorch
causil links, with SB3 2.4.1, Gymnasium 1.0 and the mujoco package; `scripts/setup.sh`
makes it as `.venv-peer`):
    .venv-peer/bin/python bench/peer_sac.py ENV [--steps N] [--warmup W] [--seed S] [--threads T]
ENV is Gymnasium's id (HalfCheetah-v5, Ant-v5). Defaults: N 2000, W 1000, S 0, T 1.

Output: one JSON object on stdout,
  {"env": .., "steps": N, "warmup": W, "steps_per_s": .., "sb3": "<version>",
   "torch": "<version>", "threads": T}
"""

import argparse
import json
import sys
import time


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("env")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--warmup", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if args.steps < 1 or args.warmup < 1 or args.threads < 1:
        sys.exit("--steps, --warmup and --threads must be at least 1")

    import gymnasium
    import stable_baselines3
    import torch
    from stable_baselines3 import SAC

    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    env = gymnasium.make(args.env)
    model = SAC(
        "MlpPolicy",
        env,
        learning_rate=3e-4,
        buffer_size=1_000_000,
        learning_starts=args.warmup,
        batch_size=256,
        tau=0.005,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        policy_kwargs={"net_arch": [256, 256]},
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    model.learn(total_timesteps=args.warmup)
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps, reset_num_timesteps=False)
    wall = time.perf_counter() - start
    print(json.dumps({
        "env": args.env,
        "steps": args.steps,
        "warmup": args.warmup,
        "steps_per_s": args.steps / wall,
        "sb3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
    }))


if __name__ == "__main__":
    main()
