#!/usr/bin/env python3
"""One SAC update in PyTorch with the paper's networks, timed beside `softq bench sac`.

The same update softq times (`src/bench.rs`, `sac_update_ms`): twin critics and their Polyak
targets, the actor and the temperature every update, Adam with L2 and gradient clipping, on a
replay of 16384 random transitions (14 observations, 4 actions), batch 256 and 4096.
Networks (paper Table structure [P], branches as the authors' code [S]):
  critic: obs FC128-ReLU-FC128, action FC128, concatenated, ReLU-FC32-ReLU-FC1;
  actor:  FC256-ReLU-FC256-ReLU, mean and std branches FC128-ReLU-FC4, softplus std,
          tanh-squashed Gaussian mapped to [0, 1].

Usage:  python3 benches/sac_torch.py [--softq PATH] [--threads 1 2] [--json]
With --softq (the softq binary), it runs `softq bench sac --json` in the same session and
prints both, with the ratio, and the update's products at the FMA peak (softq's floor_ms):
PyTorch / floor is the largest ratio any implementation could reach on this machine.
Without torch it says so and exits 0.
"""

import argparse
import json
import statistics
import subprocess
import sys
import time

try:
    import torch
    import torch.nn as nn
    import torch.nn.functional as F
except ImportError:
    print("benches/sac_torch.py: torch is not installed (pip install torch); nothing measured")
    sys.exit(0)

OBS, ACT = 14, 4
GAMMA, TAU = 0.96, 1e-3  # [T], [S]
LR_CRITIC, LR_ACTOR, LR_ALPHA = 2e-3, 1e-3, 1e-3  # [P] Table hyperpara
L2_CRITIC, L2_ACTOR = 2e-4, 1e-5  # [S]
REPLAY = 16384  # [P]


class Critic(nn.Module):
    def __init__(self):
        super().__init__()
        self.obs = nn.Sequential(nn.Linear(OBS, 128), nn.ReLU(), nn.Linear(128, 128))
        self.act = nn.Linear(ACT, 128)
        self.head = nn.Sequential(nn.ReLU(), nn.Linear(256, 32), nn.ReLU(), nn.Linear(32, 1))

    def forward(self, s, a):
        return self.head(torch.cat([self.obs(s), self.act(a)], dim=1))


class Actor(nn.Module):
    def __init__(self):
        super().__init__()
        self.body = nn.Sequential(
            nn.Linear(OBS, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU()
        )
        self.mean = nn.Sequential(nn.Linear(256, 128), nn.ReLU(), nn.Linear(128, ACT))
        self.std = nn.Sequential(nn.Linear(256, 128), nn.ReLU(), nn.Linear(128, ACT))

    def forward(self, s):
        h = self.body(s)
        mu, std = self.mean(h), F.softplus(self.std(h)) + 1e-6
        eps = torch.randn_like(mu)
        u = mu + std * eps
        t = torch.tanh(u)
        logp = (-0.5 * eps**2 - torch.log(std) - 0.5 * torch.log(torch.tensor(2 * torch.pi))).sum(1)
        logp = logp - torch.log(1 - t**2 + 1e-6).sum(1) - ACT * torch.log(torch.tensor(0.5))
        return (t + 1) / 2, logp


class Sac:
    def __init__(self, batch):
        torch.manual_seed(0)
        self.batch = batch
        self.actor = Actor()
        self.critics = nn.ModuleList([Critic(), Critic()])
        self.targets = nn.ModuleList([Critic(), Critic()])
        self.targets.load_state_dict(self.critics.state_dict())
        self.log_alpha = torch.zeros(1, requires_grad=True)
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), LR_ACTOR, weight_decay=L2_ACTOR)
        self.opt_critic = torch.optim.Adam(
            self.critics.parameters(), LR_CRITIC, weight_decay=L2_CRITIC
        )
        self.opt_alpha = torch.optim.Adam([self.log_alpha], LR_ALPHA)
        self.s = torch.rand(REPLAY, OBS) * 2 - 1
        self.a = torch.rand(REPLAY, ACT)
        self.r = torch.full((REPLAY,), 0.5)
        self.s2 = torch.rand(REPLAY, OBS) * 2 - 1
        self.d = torch.zeros(REPLAY)

    def update(self):
        i = torch.randint(0, REPLAY, (self.batch,))
        s, a, r, s2, d = self.s[i], self.a[i], self.r[i], self.s2[i], self.d[i]
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            a2, logp2 = self.actor(s2)
            q_t = torch.min(self.targets[0](s2, a2), self.targets[1](s2, a2)).squeeze(1)
            y = r + GAMMA * (1 - d) * (q_t - alpha * logp2)
        loss_q = sum(0.5 * F.mse_loss(c(s, a).squeeze(1), y) for c in self.critics)
        self.opt_critic.zero_grad()
        loss_q.backward()
        nn.utils.clip_grad_norm_(self.critics.parameters(), 1.0)
        self.opt_critic.step()

        a_new, logp = self.actor(s)
        q = torch.min(self.critics[0](s, a_new), self.critics[1](s, a_new)).squeeze(1)
        loss_pi = (alpha * logp - q).mean()
        self.opt_actor.zero_grad()
        loss_pi.backward()
        nn.utils.clip_grad_norm_(self.actor.parameters(), 1.0)
        self.opt_actor.step()

        loss_alpha = -(self.log_alpha * (logp.detach() - ACT)).mean()
        self.opt_alpha.zero_grad()
        loss_alpha.backward()
        self.opt_alpha.step()

        with torch.no_grad():
            for p, pt in zip(self.critics.parameters(), self.targets.parameters()):
                pt.mul_(1 - TAU).add_(p, alpha=TAU)


def ms_per_update(batch, threads, updates):
    torch.set_num_threads(threads)
    agent = Sac(batch)
    agent.update()
    times = []
    for _ in range(updates):
        start = time.perf_counter()
        agent.update()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--softq", help="path of the softq binary, to time it in the same run")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = []
    for threads in args.threads:
        for batch, updates in [(256, 41), (4096, 9)]:
            rows.append(
                {"batch": batch, "threads": threads, "torch_ms": ms_per_update(batch, threads, updates)}
            )
    if args.softq:
        out = subprocess.run(
            [args.softq, "--threads", str(max(args.threads)), "bench", "sac", "--json"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        softq = {(r["batch"], r["threads"]): r for r in json.loads(out)["rows"]}
        for row in rows:
            theirs = softq.get((row["batch"], row["threads"]))
            if theirs:
                row["softq_ms"] = theirs["ms_per_update"]
                row["torch_over_softq"] = row["torch_ms"] / row["softq_ms"]
                # The same update's products at the FMA peak: no implementation is faster
                # here, so torch_ms / floor_ms is the largest ratio any could reach.
                row["floor_ms"] = theirs.get("floor_ms")
                if row["floor_ms"]:
                    row["torch_over_floor"] = row["torch_ms"] / row["floor_ms"]
    report = {"torch": torch.__version__, "rows": rows}
    if args.json:
        print(json.dumps(report))
        return
    print(f"PyTorch {torch.__version__}: ms per SAC update (median), paper networks")
    print("| batch | threads | PyTorch ms | softq ms | PyTorch / softq | floor ms | PyTorch / floor |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        softq = f"{r['softq_ms']:.2f}" if r.get("softq_ms") else "–"
        ratio = f"{r['torch_over_softq']:.2f}x" if r.get("torch_over_softq") else "–"
        floor = f"{r['floor_ms']:.2f}" if r.get("floor_ms") else "–"
        most = f"{r['torch_over_floor']:.2f}x" if r.get("torch_over_floor") else "–"
        print(f"| {r['batch']} | {r['threads']} | {r['torch_ms']:.2f} | {softq} | {ratio} | {floor} | {most} |")
    if any(r.get("floor_ms") for r in rows):
        print(
            "\nfloor: the update's products at this machine's FMA peak (softq bench sac); "
            "PyTorch / floor is the largest ratio any implementation could reach here."
        )


if __name__ == "__main__":
    main()
