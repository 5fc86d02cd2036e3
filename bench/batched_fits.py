"""What batching fits into one network could buy on this machine, measured before building it.

E fits of BC's shape (half-cheetah: 17 -> 256 -> 256 -> 6, minibatch 128, Adam) trained
for the same steps two ways on Debian's python3-torch (the libtorch causil links): one
network each, stepped in turn, against one batched network whose every layer is a single
`torch.baddbmm` over the E fits' weights (E x in x out) and minibatches (E x 128 x in).
It prints the milliseconds per fit and step of both and their ratio, for E = 1, 4 and 8 on
1 and 2 torch threads, each the median of interleaved rounds.

Usage: /usr/bin/python3 bench/batched_fits.py [--steps N] [--rounds R]
(defaults 200 and 5).

Output: one line per (threads, E): `threads T fits E: separate S ms, batched B ms, ratio S/B`.
"""

import argparse
import statistics
import time

import torch

WIDTHS = [17, 256, 256, 6]
BATCH = 128


def separate(fits):
    nets = [
        torch.nn.Sequential(
            torch.nn.Linear(WIDTHS[0], WIDTHS[1]), torch.nn.ReLU(),
            torch.nn.Linear(WIDTHS[1], WIDTHS[2]), torch.nn.ReLU(),
            torch.nn.Linear(WIDTHS[2], WIDTHS[3]),
        )
        for _ in range(fits)
    ]
    opts = [torch.optim.Adam(n.parameters(), 3e-4) for n in nets]
    xs = [torch.randn(BATCH, WIDTHS[0]) for _ in range(fits)]
    ys = [torch.randn(BATCH, WIDTHS[-1]) for _ in range(fits)]

    def step():
        for net, opt, x, y in zip(nets, opts, xs, ys):
            opt.zero_grad()
            ((net(x) - y) ** 2).mean().backward()
            opt.step()

    return step


def batched(fits):
    pairs = list(zip(WIDTHS[:-1], WIDTHS[1:]))
    weights = [(torch.randn(fits, i, o) / i ** 0.5).requires_grad_() for i, o in pairs]
    biases = [torch.zeros(fits, 1, o, requires_grad=True) for _, o in pairs]
    opt = torch.optim.Adam(weights + biases, 3e-4)
    x = torch.randn(fits, BATCH, WIDTHS[0])
    y = torch.randn(fits, BATCH, WIDTHS[-1])

    def step():
        opt.zero_grad()
        h = x
        for layer, (w, b) in enumerate(zip(weights, biases)):
            h = torch.baddbmm(b, h, w)
            if layer + 1 < len(weights):
                h = h.relu()
        # Each fit's own mean loss, summed: each fit's gradient is its own.
        (((h - y) ** 2).mean(dim=(1, 2)).sum()).backward()
        opt.step()

    return step


def ms_per_step(step, steps):
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return 1e3 * (time.perf_counter() - start) / steps


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    torch.manual_seed(0)
    for threads in (1, 2):
        torch.set_num_threads(threads)
        for fits in (1, 4, 8):
            steps = {"separate": separate(fits), "batched": batched(fits)}
            for step in steps.values():
                ms_per_step(step, 20)
            times = {name: [] for name in steps}
            for _ in range(args.rounds):
                for name, step in steps.items():
                    times[name].append(ms_per_step(step, args.steps) / fits)
            s, b = (statistics.median(times[k]) for k in ("separate", "batched"))
            print(f"threads {threads} fits {fits}: separate {s:.3f} ms, batched {b:.3f} ms, ratio {s / b:.2f}")


if __name__ == "__main__":
    main()
