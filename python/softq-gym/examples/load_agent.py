"""One of softq's trained agents in PyTorch, walking the Python environment.

    pip install torch safetensors              # beside softq_gym, gymnasium and numpy
    python python/softq-gym/examples/load_agent.py results/cache/train/<hash> \
        [--trace results/cache/evaluate/<hash>/trace.csv]

A ``train`` stage's folder holds ``actor.safetensors`` with PyTorch's tensor names and layouts
and ``agent.toml`` with its widths. The actor [P, S]: a 256-256 ReLU trunk, then a mean and a
std branch (128, ReLU, then one output per action each; softplus on the std); the action is
(tanh(mean) + 1) / 2 in evaluation. This rebuilds it as ``torch.nn`` modules, loads the file
with ``strict=True`` (every name and shape must match), and walks the deterministic policy on
``SoftQ`` with the stage's environment options (no noise, as softq's ``evaluate`` stage). With
``--trace`` (that agent's ``evaluate`` trace) it compares the actions step by step: PyTorch sums
in another order than softq, so they agree to float32 rounding, not bit for bit.
"""

import argparse
import csv
import os
try:
    import tomllib  # Python >= 3.11
except ImportError:  # pragma: no cover - Python 3.9 and 3.10
    import tomli as tomllib

import numpy as np
import torch
from safetensors.torch import load_file
from torch import nn

import softq_gym


class Actor(nn.Module):
    """softq's actor (src/nn/actor_critic.rs) under the same tensor names."""

    def __init__(self, obs_dim, act_dim, body, branch):
        super().__init__()
        self.body = nn.Sequential(
            nn.Linear(obs_dim, body[0]), nn.ReLU(), nn.Linear(body[0], body[1]), nn.ReLU()
        )
        self.mean = nn.Sequential(nn.Linear(body[1], branch), nn.ReLU(), nn.Linear(branch, act_dim))
        self.std = nn.Sequential(nn.Linear(body[1], branch), nn.ReLU(), nn.Linear(branch, act_dim))

    def forward(self, obs):
        """The mean action in [0, 1] and σ = softplus(std branch)."""
        h = self.body(obs)
        return (torch.tanh(self.mean(h)) + 1) / 2, nn.functional.softplus(self.std(h))


def load_actor(folder):
    with open(os.path.join(folder, "agent.toml"), "rb") as f:
        agent = tomllib.load(f)
    widths = agent["config"]["widths"]
    actor = Actor(agent["obs_dim"], agent["act_dim"], widths["actor_body"], widths["actor_branch"])
    actor.load_state_dict(load_file(os.path.join(folder, "actor.safetensors")), strict=True)
    return actor.eval()


def stage_options(folder):
    """The environment options of the train stage's manifest (its spec's env table)."""
    with open(os.path.join(folder, "manifest.toml"), "rb") as f:
        env = tomllib.load(f)["config"]["env"]
    opts, reward = env["options"], env["reward"]
    return dict(
        action_space=opts["action_space"],
        binary_contacts=opts["binary_contacts"],
        v_ref=reward["v_ref"],
        eps4=reward["eps4"],
        lateral_penalty=reward["lateral_penalty"],
    )


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("agent", help="a train stage's folder (results/cache/train/<hash>)")
    parser.add_argument("--trace", help="the agent's evaluate trace.csv, to compare actions")
    parser.add_argument("--robot", default=None)
    args = parser.parse_args()

    actor = load_actor(args.agent)
    env = softq_gym.SoftQ(robot=args.robot, noise=False, **stage_options(args.agent))
    obs, _ = env.reset(seed=0)
    actions, total, done = [], 0.0, False
    with torch.no_grad():
        while not done:
            a, _ = actor(torch.as_tensor(obs, dtype=torch.float32))
            actions.append(a.numpy().astype(np.float64))
            obs, reward, terminated, truncated, info = env.step(actions[-1])
            total += reward
            done = terminated or truncated
    m = info["metrics"]
    print(
        f"PyTorch actor on softq_gym.SoftQ: {len(actions)} steps, return {total:.2f}, "
        f"speed {m['speed_m_s']:.4f} m/s, stability {m['stability']:.3f}, "
        f"COT {m['cot_j_per_kg_m']:.1f} J/kg/m, swing period {m['swing_period_s']:.3f} s"
    )
    if args.trace:
        with open(args.trace) as f:
            rows = list(csv.DictReader(f))
        names = [k for k in rows[0] if k.startswith("a_")]
        # Row 0 is the start (the rest action); row k + 1 the state after action k.
        theirs = np.array([[float(r[k]) for k in names] for r in rows[1:]])
        n = min(len(theirs), len(actions))
        gap = np.abs(np.array(actions[:n]) - theirs[:n]).max(axis=1)
        first = next((k for k in range(n) if gap[k] > 1e-3), None)
        print(
            f"against softq's evaluate trace: max |Δa| {gap[:10].max():.2e} over the first 10 "
            f"steps, {gap.max():.2e} over all {n}; "
            + ("never above 1e-3" if first is None else f"first above 1e-3 at step {first}")
        )


if __name__ == "__main__":
    main()
