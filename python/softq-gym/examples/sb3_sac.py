"""Stable-Baselines3's SAC on the SoftQ task, with the paper's SAC settings where SB3 has them.

    pip install stable-baselines3 torch        # beside softq_gym, gymnasium and numpy
    python python/softq-gym/examples/sb3_sac.py --steps 5000

Trains on ``SoftQ`` (the simulator, eq. 12 at v_ref, the training noise, the previous action in
the observation: what softq's MFRL ``train`` stage trains on), printing each episode's return,
then walks the deterministic policy for 5 s without noise and prints the paper's evaluation
metrics. For scale: standing still scores about +5 per 100-step episode under eq. 12, the
expert trot about 43 at v_ref = 0.2, and softq's own MFRL agents about 11 at episode 100 and
42 at episode 200 (results/gait_diagnosis). A few thousand steps show the pipeline working,
not a gait; the paper trains MFRL for 600 episodes (60 000 steps).
"""

import argparse
import time

import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback

import softq_gym


class EpisodeLog(BaseCallback):
    """Prints every episode's return and length as it ends."""

    def __init__(self):
        super().__init__()
        self.episode_return = 0.0
        self.episodes = 0

    def _on_step(self) -> bool:
        self.episode_return += float(self.locals["rewards"][0])
        info = self.locals["infos"][0]
        if self.locals["dones"][0]:
            self.episodes += 1
            speed = info.get("metrics", {}).get("speed_m_s", float("nan"))
            print(
                f"episode {self.episodes:4d}  steps {self.num_timesteps:6d}  "
                f"return {self.episode_return:7.2f}  speed {speed:6.3f} m/s"
            )
            self.episode_return = 0.0
        return True


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--v-ref", type=float, default=0.2)
    parser.add_argument("--robot", default=None, help="a softq robot file (default robots/softq.toml)")
    args = parser.parse_args()
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)

    env = softq_gym.SoftQ(robot=args.robot, v_ref=args.v_ref)
    model = SAC(
        "MlpPolicy",
        env,
        # [P] Table hyperpara and [S]/[T] where softq's SacConfig takes them: gamma 0.96 [T],
        # tau 1e-3 [S], replay 16384 [P], 1000 random warm-up steps, the actor's 256-256 trunk [P].
        # SB3 has one learning rate for all (the actor's 1e-3 [P]), a 256-256 critic (the
        # paper's is 128-128 | 128 -> 32 -> 1) and batch 256 (softq's standard profile; the
        # paper's 4096 is slow on a CPU).
        learning_rate=1e-3,
        buffer_size=16384,
        learning_starts=1000,
        batch_size=256,
        tau=1e-3,
        gamma=0.96,
        train_freq=1,
        gradient_steps=1,
        target_entropy=-4.0,
        policy_kwargs=dict(net_arch=dict(pi=[256, 256], qf=[256, 256])),
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps, callback=EpisodeLog())
    wall = time.perf_counter() - start
    print(f"trained {args.steps} steps in {wall:.0f} s ({args.steps / wall:.0f} steps/s)")

    walk = softq_gym.SoftQ(robot=args.robot, v_ref=args.v_ref, noise=False)
    obs, _ = walk.reset(seed=args.seed)
    total, done = 0.0, False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = walk.step(action)
        total += reward
        done = terminated or truncated
    m = info["metrics"]
    print(
        f"deterministic walk: return {total:.2f}, speed {m['speed_m_s']:.3f} m/s, "
        f"stability {m['stability']:.3f}, COT {m['cot_j_per_kg_m']:.1f} J/kg/m, "
        f"{'fell' if terminated else 'stood 5 s'}; action spread after 2 s "
        f"{np.std(model.predict(obs, deterministic=True)[0]):.3f}"
    )


if __name__ == "__main__":
    main()
