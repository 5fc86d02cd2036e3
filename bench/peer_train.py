"""The peer of `causil bench train --peer`: the paper's three PyTorch training loops, DeepIV's
first stage and a DFIV step, timed.

What it measures: wall-clock milliseconds per gradient step (time.perf_counter) of
  - BC: one Adam step of the policy (obs -> act) on the MSE of a minibatch;
  - ResiduIL: one move of each player of the game, policy pi (obs -> act) and adversary f
    (z -> act), each with optimistic Adam (OAdam), on one minibatch;
  - DoubIL stage 2: one Adam step of the policy on the double-sample loss over the K fresh
    states of a minibatch (half of them through the policy without gradient, half with);
  - DeepIV stage 1 (also DML-IV's model of the states): one Adam step of a mixture density
    network z -> (M logits, M x o means, M x o log standard deviations clamped to [-7, 2])
    on the negative log-likelihood of a minibatch's states, the model causil's deepiv.rs
    fits;
  - DFIV: one step of each feature network on a minibatch (its first half for stage 1,
    the second for stage 2): the closed-form ridge regressions of the state's features
    on the instrument's and of the actions on their prediction, in float64 and
    differentiated through the solves, Adam on the instrument's network through stage 1
    and on the policy's hidden layers through stage 2, then the stage-2 coefficients
    written into the output layer: the step of causil's dfiv.rs in its plain form (ours
    sums a minibatch in float32 and holds each stage's solution fixed in its gradient,
    which is the same gradient);
the first three written as the paper's reference implementation (github.com/gkswamy98/
causal_il, src/learners/{bc,residuil,doubil_pybullet}.py) writes them, the last two (the
paper has neither) in the same style: plain torch.nn.Linear MLPs with ReLU,
zero_grad / forward / loss / backward / step from Python, one thread, denormals flushed,
no torch.jit. It is the baseline causil's Rust loops are compared against, on the
same data in the same run. Each loop gets W untimed warm-up steps, then N timed ones.

Usage (Debian's Python, whose python3-torch is the libtorch causil links):
    /usr/bin/python3 bench/peer_train.py DIR [--steps N] [--warmup W] [--threads T]
    (N 2000, W 200, T 1)

DIR, written by `causil bench train --peer`:
  peer.json   {"rows": n, "obs_dim": o, "act_dim": a, "z_dim": zd, "samples": K,
               "batch": 128, "hidden": [256, 256],
               "bc": {"lr": 3e-4, "weight_decay": 1e-3},
               "residuil": {"lr": 5e-5, "betas": [0.0, 0.01],
                            "adversary_penalty": 1e-3, "bc_reg": 0.0},
               "doubil": {"lr": 3e-4, "weight_decay": 1e-3},
               "deepiv": {"components": 5, "lr": 3e-4, "weight_decay": 0.0},
               "dfiv": {"batch": 1024, "ridge": 0.01, "lr": 1e-3,
                        "instrument_hidden": [256, 256]}}
              (residuil may also carry "weight_decay" (L2, default 0) and
              "adversary_hidden" (default: hidden))
  z.f32       n x zd      instrument (past observation), normalised
  obs.f32     n x o       state, normalised
  act.f32     n x a       recorded (noisy) action
  fresh.f32   n x K x o   K fresh states per row, resimulated from the instrument's state
  all little-endian float32, row-major.

Output: one JSON object on stdout,
  {"bc_ms": .., "residuil_ms": .., "doubil_stage2_ms": .., "deepiv_stage1_ms": ..,
   "dfiv_ms": .., "torch": "<version>", "threads": T, "steps": N}
Exit code 1, with a message on stderr, for a malformed DIR (missing or unreadable file,
missing or invalid field, file of the wrong size).
"""

import argparse
import json
import math
import os
import sys
import time

import numpy as np
import torch
from torch import nn


class Malformed(Exception):
    """DIR does not hold what the interface says."""


# ----------------------------------------------------------------------------- input


def _positive_int(cfg, key, where="peer.json"):
    if key not in cfg:
        raise Malformed(f"{where}: missing '{key}'")
    v = cfg[key]
    if not isinstance(v, int) or isinstance(v, bool) or v < 1:
        raise Malformed(f"{where}: '{key}' must be an integer >= 1, got {v!r}")
    return v


def _number(cfg, key, where, default=None, lo=0.0, below=None):
    v = cfg.get(key, default)
    if v is None:
        raise Malformed(f"{where}: missing '{key}'")
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
        raise Malformed(f"{where}: '{key}' must be a finite number, got {v!r}")
    if v < lo or (below is not None and v >= below):
        bound = f"in [{lo}, {below})" if below is not None else f">= {lo}"
        raise Malformed(f"{where}: '{key}' must be {bound}, got {v!r}")
    return float(v)


def _widths(v, where):
    if not isinstance(v, list) or not all(
        isinstance(w, int) and not isinstance(w, bool) and w >= 1 for w in v
    ):
        raise Malformed(f"{where} must be a list of integers >= 1, got {v!r}")
    return v


def _section(cfg, key):
    v = cfg.get(key)
    if not isinstance(v, dict):
        raise Malformed(f"peer.json: '{key}' must be an object, got {v!r}")
    return v


def read_config(d):
    path = os.path.join(d, "peer.json")
    try:
        with open(path, encoding="utf-8") as fh:
            cfg = json.load(fh)
    except OSError as e:
        raise Malformed(f"cannot read {path}: {e.strerror or e}")
    except ValueError as e:
        raise Malformed(f"{path} is not valid JSON: {e}")
    if not isinstance(cfg, dict):
        raise Malformed(f"{path} must hold a JSON object")
    c = {k: _positive_int(cfg, k) for k in ("rows", "obs_dim", "act_dim", "z_dim", "samples", "batch")}
    if c["samples"] < 2 or c["samples"] % 2:
        raise Malformed(f"peer.json: 'samples' must be even and >= 2 (two halves), got {c['samples']}")
    c["hidden"] = _widths(cfg.get("hidden"), "peer.json: 'hidden'")
    bc, res, dbl, div = (_section(cfg, k) for k in ("bc", "residuil", "doubil", "deepiv"))
    c["bc"] = {k: _number(bc, k, "peer.json: bc") for k in ("lr", "weight_decay")}
    c["doubil"] = {k: _number(dbl, k, "peer.json: doubil") for k in ("lr", "weight_decay")}
    c["deepiv"] = {k: _number(div, k, "peer.json: deepiv") for k in ("lr", "weight_decay")}
    c["deepiv"]["components"] = _positive_int(div, "components", "peer.json: deepiv")
    dfv = _section(cfg, "dfiv")
    c["dfiv"] = {
        "batch": _positive_int(dfv, "batch", "peer.json: dfiv"),
        "ridge": _number(dfv, "ridge", "peer.json: dfiv"),
        "lr": _number(dfv, "lr", "peer.json: dfiv"),
        "instrument_hidden": _widths(dfv.get("instrument_hidden"), "peer.json: dfiv: 'instrument_hidden'"),
    }
    if c["dfiv"]["batch"] < 4:
        raise Malformed(f"peer.json: dfiv: 'batch' must be at least 4, got {c['dfiv']['batch']}")
    betas = res.get("betas")
    if not isinstance(betas, list) or len(betas) != 2:
        raise Malformed(f"peer.json: residuil: 'betas' must be a list of two numbers, got {betas!r}")
    b = {"betas[0]": betas[0], "betas[1]": betas[1]}
    c["residuil"] = {
        "lr": _number(res, "lr", "peer.json: residuil"),
        "betas": (
            _number(b, "betas[0]", "peer.json: residuil", below=1.0),
            _number(b, "betas[1]", "peer.json: residuil", below=1.0),
        ),
        "adversary_penalty": _number(res, "adversary_penalty", "peer.json: residuil"),
        "bc_reg": _number(res, "bc_reg", "peer.json: residuil"),
        "weight_decay": _number(res, "weight_decay", "peer.json: residuil", default=0.0),
        "adversary_hidden": _widths(
            res.get("adversary_hidden", c["hidden"]), "peer.json: residuil: 'adversary_hidden'"
        ),
    }
    return c


def read_matrix(d, name, shape):
    """A little-endian f32 file of exactly `shape` (row-major) as a float32 tensor."""
    path = os.path.join(d, name)
    want = int(np.prod(shape))
    try:
        size = os.path.getsize(path)
        if size != 4 * want:
            raise Malformed(
                f"{path}: {size} bytes, but {' x '.join(map(str, shape))} float32 is {4 * want}"
            )
        data = np.fromfile(path, dtype="<f4")
    except OSError as e:
        raise Malformed(f"cannot read {path}: {e.strerror or e}")
    return torch.from_numpy(data.astype(np.float32, copy=False).reshape(shape))


def read_dir(d):
    if not os.path.isdir(d):
        raise Malformed(f"{d} is not a directory")
    c = read_config(d)
    n, o, a, zd, k = (c[x] for x in ("rows", "obs_dim", "act_dim", "z_dim", "samples"))
    data = {
        "z": read_matrix(d, "z.f32", (n, zd)),
        "obs": read_matrix(d, "obs.f32", (n, o)),
        "act": read_matrix(d, "act.f32", (n, a)),
        "fresh": read_matrix(d, "fresh.f32", (n, k, o)),
    }
    return c, data


# ------------------------------------------------------------------------ networks


class MLP(nn.Module):
    """in_dim -> hidden.. -> out_dim, ReLU between, torch's default Linear init."""

    def __init__(self, in_dim, out_dim, hidden):
        super().__init__()
        widths = [in_dim] + list(hidden) + [out_dim]
        self.layers = nn.ModuleList(nn.Linear(i, j) for i, j in zip(widths[:-1], widths[1:]))

    def forward(self, x):
        for layer in self.layers[:-1]:
            x = torch.relu(layer(x))
        return self.layers[-1](x)


class OAdam(torch.optim.Optimizer):
    """Optimistic Adam (Daskalakis et al., "Training GANs with Optimism", 2018), the update
    of causil's optim.rs:
        g += weight_decay * theta                          (L2)
        m = b1 m + (1 - b1) g,  v = b2 v + (1 - b2) g^2
        s_t = (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps)
        theta <- theta - lr (2 s_t - s_{t-1}),  s_0 = 0
    i.e. the reference's AGMM OAdam (undo half of the last step, take twice the new one)."""

    def __init__(self, params, lr, betas, eps=1e-8, weight_decay=0.0):
        super().__init__(params, dict(lr=lr, betas=betas, eps=eps, weight_decay=weight_decay))

    @torch.no_grad()
    def step(self):
        for group in self.param_groups:
            lr, (b1, b2), eps, wd = group["lr"], group["betas"], group["eps"], group["weight_decay"]
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = self.state[p]
                if not state:
                    state["t"] = 0
                    state["m"] = torch.zeros_like(p)
                    state["v"] = torch.zeros_like(p)
                    state["prev"] = torch.zeros_like(p)
                state["t"] += 1
                t, m, v, prev = state["t"], state["m"], state["v"], state["prev"]
                g = p.grad if wd == 0 else p.grad.add(p, alpha=wd)
                m.mul_(b1).add_(g, alpha=1 - b1)
                v.mul_(b2).addcmul_(g, g, value=1 - b2)
                denom = v.sqrt().div_(math.sqrt(1 - b2**t)).add_(eps)
                s = m.div(denom).div_(1 - b1**t)
                p.add_(s, alpha=-2 * lr).add_(prev, alpha=lr)
                prev.copy_(s)


# --------------------------------------------------------------------------- loops
#
# Each maker returns a closure that takes one gradient step on a fresh minibatch.


def make_bc(c, data):
    obs, act = data["obs"], data["act"]
    n, batch = c["rows"], c["batch"]
    pi = MLP(c["obs_dim"], c["act_dim"], c["hidden"])
    opt = torch.optim.Adam(pi.parameters(), lr=c["bc"]["lr"], weight_decay=c["bc"]["weight_decay"])
    loss_fn = nn.MSELoss()

    def step():
        idx = torch.randint(n, (batch,))
        states, actions = obs[idx], act[idx]
        opt.zero_grad()
        loss = loss_fn(pi(states), actions)
        loss.backward()
        opt.step()

    return step


def make_residuil(c, data):
    # The game min_pi max_f E[2 (a - pi(s)) . f(z) - |f(z)|^2]: the policy's move against
    # the current adversary (plus the BC term when its weight is positive), then the
    # adversary's against the moved policy (plus its output-norm penalty), each with OAdam,
    # as the reference's residuil.py and causil's residuil.rs take them; like the
    # reference, neither move detaches the other player (its gradients are computed and
    # discarded by that player's next zero_grad).
    z, obs, act = data["z"], data["obs"], data["act"]
    n, batch = c["rows"], c["batch"]
    r = c["residuil"]
    pi = MLP(c["obs_dim"], c["act_dim"], c["hidden"])
    f = MLP(c["z_dim"], c["act_dim"], r["adversary_hidden"])
    opt_pi = OAdam(pi.parameters(), lr=r["lr"], betas=r["betas"], weight_decay=r["weight_decay"])
    opt_f = OAdam(f.parameters(), lr=r["lr"], betas=r["betas"], weight_decay=r["weight_decay"])
    bc_reg, penalty = r["bc_reg"], r["adversary_penalty"]

    def step():
        idx = torch.randint(n, (batch,))
        states, instruments, actions = obs[idx], z[idx], act[idx]

        opt_pi.zero_grad()
        residual = actions - pi(states)
        pred_residual = f(instruments)
        loss = torch.mean(torch.sum(2 * residual * pred_residual, dim=1))
        if bc_reg > 0:
            loss = loss + bc_reg * torch.mean(torch.sum(residual * residual, dim=1))
        loss.backward()
        opt_pi.step()

        opt_f.zero_grad()
        residual = actions - pi(states)
        pred_residual = f(instruments)
        value = torch.mean(torch.sum(2 * residual * pred_residual - pred_residual * pred_residual, dim=1))
        loss = -value + penalty * torch.linalg.norm(pred_residual)
        loss.backward()
        opt_f.step()

    return step


def make_doubil_stage2(c, data):
    # The paper's double-sample loss (appendix, "For implementing the double samples"):
    #   L(pi) = E_s[ stopgrad(E_1[a - pi(s~) | z]) . E_2[a - pi(s~) | z] ]
    # with E_1, E_2 the means over two disjoint random halves of the K fresh states of each
    # row; the first half goes through the policy without gradient, one forward pass per
    # sample, as in the reference's doubil_pybullet.py.
    fresh, act = data["fresh"], data["act"]
    n, batch, k = c["rows"], c["batch"], c["samples"]
    half = k // 2
    d = c["doubil"]
    pi = MLP(c["obs_dim"], c["act_dim"], c["hidden"])
    opt = torch.optim.Adam(pi.parameters(), lr=d["lr"], weight_decay=d["weight_decay"])

    def step():
        idx = torch.randint(n, (batch,))
        actions = act[idx]
        order = torch.randperm(k).tolist()
        opt.zero_grad()
        outputs_1 = 0
        outputs_2 = 0
        for i in range(half):
            with torch.no_grad():
                outputs_1 = outputs_1 + pi(fresh[idx, order[i]])
            outputs_2 = outputs_2 + pi(fresh[idx, order[half + i]])
        factor_1 = (actions - outputs_1 / half).detach()
        factor_2 = actions - outputs_2 / half
        loss = torch.mean(torch.sum(factor_1 * factor_2, dim=1))
        loss.backward()
        opt.step()

    return step


def make_deepiv_stage1(c, data):
    # The mixture's NLL, -mean_i log sum_m w_m(z_i) N(s_i; mu_m(z_i), diag(sd_m(z_i)^2)),
    # with w the softmax of the logits and sd the exponential of the clamped log sd.
    z, obs = data["z"], data["obs"]
    n, batch, o = c["rows"], c["batch"], c["obs_dim"]
    d = c["deepiv"]
    m = d["components"]
    g = MLP(c["z_dim"], m * (1 + 2 * o), c["hidden"])
    opt = torch.optim.Adam(g.parameters(), lr=d["lr"], weight_decay=d["weight_decay"])
    log_2pi = math.log(2 * math.pi)

    def step():
        idx = torch.randint(n, (batch,))
        instruments, states = z[idx], obs[idx]
        opt.zero_grad()
        out = g(instruments)
        log_w = torch.log_softmax(out[:, :m], dim=1)
        mu = out[:, m : m + m * o].reshape(batch, m, o)
        log_sd = out[:, m + m * o :].reshape(batch, m, o).clamp(-7.0, 2.0)
        standard = (states.unsqueeze(1) - mu) / log_sd.exp()
        log_density = torch.sum(-0.5 * standard**2 - log_sd - 0.5 * log_2pi, dim=2)
        loss = -torch.logsumexp(log_w + log_density, dim=1).mean()
        loss.backward()
        opt.step()

    return step


def make_dfiv(c, data):
    # phi(s) = [1, the policy's last hidden layer], psi(z) = [1, z, relu(g(z))]; stage 1
    # V = ridge(psi1, phi1) trains g (phi fixed), stage 2 u = ridge(psi2 V, a2) trains the
    # policy's hidden layers through V (psi fixed); u is the policy's output layer.
    z, obs, act = data["z"], data["obs"], data["act"]
    n = c["rows"]
    d = c["dfiv"]
    batch, lam = d["batch"], d["ridge"]
    half = batch // 2
    pi = MLP(c["obs_dim"], c["act_dim"], c["hidden"])
    widths = d["instrument_hidden"]
    g = MLP(c["z_dim"], widths[-1], widths[:-1])
    opt_pi = torch.optim.Adam(pi.parameters(), lr=d["lr"])
    opt_g = torch.optim.Adam(g.parameters(), lr=d["lr"])

    def ones(x):
        return torch.cat([torch.ones(x.shape[0], 1), x], dim=1)

    def phi(s):
        for layer in pi.layers[:-1]:
            s = torch.relu(layer(s))
        return ones(s)

    def psi(instruments):
        return ones(torch.cat([instruments, torch.relu(g(instruments))], dim=1))

    def ridge(x, y):
        x, y = x.double(), y.double()
        gram = x.T @ x / x.shape[0] + lam * torch.eye(x.shape[1], dtype=torch.float64)
        return torch.linalg.solve(gram, x.T @ y / x.shape[0]).float()

    def ridge_loss(x, y, w):
        return torch.sum((y - x @ w) ** 2, dim=1).mean() + lam * torch.sum(w**2)

    def step():
        idx = torch.randint(n, (batch,))
        first, second = idx[:half], idx[half:]
        z1, z2, a2 = z[first], z[second], act[second]
        phi1 = phi(obs[first])

        opt_g.zero_grad()
        psi1 = psi(z1)
        fixed = phi1.detach()
        ridge_loss(psi1, fixed, ridge(psi1, fixed)).backward()
        opt_g.step()

        opt_pi.zero_grad()
        with torch.no_grad():
            psi1, psi2 = psi(z1), psi(z2)
        phi2_hat = psi2 @ ridge(psi1, phi1)
        u = ridge(phi2_hat, a2)
        ridge_loss(phi2_hat, a2, u).backward()
        opt_pi.step()
        with torch.no_grad():
            out = pi.layers[-1]
            out.weight.copy_(u[1:].T)
            out.bias.copy_(u[0])

    return step


def time_loop(make, c, data, steps, warmup, seed):
    torch.manual_seed(seed)
    step = make(c, data)
    for _ in range(warmup):
        step()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return 1e3 * (time.perf_counter() - start) / steps


# ---------------------------------------------------------------------------- main


def main(argv=None):
    parser = argparse.ArgumentParser(
        description="The paper's PyTorch training loops, ms per gradient step "
        "(the peer of `causil bench train --peer`)."
    )
    parser.add_argument("dir", metavar="DIR", help="directory with peer.json and the .f32 files")
    parser.add_argument("--steps", type=int, default=2000, help="timed steps per loop (2000)")
    parser.add_argument("--warmup", type=int, default=200, help="untimed steps before them (200)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1)")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.warmup < 0 or args.threads < 1:
        parser.error("--steps and --threads must be >= 1 and --warmup >= 0")

    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)

    try:
        c, data = read_dir(args.dir)
    except Malformed as e:
        print(f"peer_train: {e}", file=sys.stderr)
        return 1

    result = {
        "bc_ms": time_loop(make_bc, c, data, args.steps, args.warmup, 0),
        "residuil_ms": time_loop(make_residuil, c, data, args.steps, args.warmup, 1),
        "doubil_stage2_ms": time_loop(make_doubil_stage2, c, data, args.steps, args.warmup, 2),
        "deepiv_stage1_ms": time_loop(make_deepiv_stage1, c, data, args.steps, args.warmup, 3),
        "dfiv_ms": time_loop(make_dfiv, c, data, args.steps, args.warmup, 4),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "steps": args.steps,
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
