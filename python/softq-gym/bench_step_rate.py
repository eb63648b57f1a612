"""Environment steps per second from Python, to set beside the Rust loop's rate from
`softq bench sim --json` run on the same machine at the same time: the single environment
(`SoftQ.step` with the expert trot) and the vector environment (`SoftQVector`, N simulators
stepped on 1 and on 2 threads; the Rust core releases the GIL while it steps); with
SOFTQ_FIT and SOFTQ_FIT_DATA (a `fit` stage's and its `collect` stage's folders), also the
surrogate's (`SoftQSurrogateVector` at 1 and 64 environments: one network call a step).
Usage: python bench_step_rate.py [steps] [num_envs]"""

import json
import os
import sys
import time

import numpy as np

import softq_gym

steps = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
num_envs = int(sys.argv[2]) if len(sys.argv) > 2 else 2


def best_of(repeats, run):
    best = 0.0
    for r in range(repeats):
        best = max(best, run(r))
    return best


def single(repeat):
    env = softq_gym.SoftQ(noise=True, max_steps=10**9)
    env.reset(seed=repeat)
    start = time.perf_counter()
    for k in range(steps):
        env.step(softq_gym.expert_action(k * env.ts))
    return steps / (time.perf_counter() - start)


def vector(threads):
    def run(repeat):
        vec = softq_gym.SoftQVector(num_envs=num_envs, threads=threads, max_steps=10**9)
        vec.reset(seed=repeat)
        per_env = steps // num_envs
        start = time.perf_counter()
        for k in range(per_env):
            a = np.asarray(softq_gym.expert_action(k * 0.05))
            vec.step(np.tile(a, (num_envs, 1)))
        rate = per_env * num_envs / (time.perf_counter() - start)
        vec.close()
        return rate

    return run


def surrogate(n):
    def run(repeat):
        vec = softq_gym.SoftQSurrogateVector(
            os.environ["SOFTQ_FIT"], os.environ["SOFTQ_FIT_DATA"], num_envs=n, max_steps=10**9
        )
        vec.reset(seed=repeat)
        per_env = max(steps // n, 50)
        start = time.perf_counter()
        for k in range(per_env):
            a = np.asarray(softq_gym.expert_action(k * 0.05))
            vec.step(np.tile(a, (n, 1)))
        return per_env * n / (time.perf_counter() - start)

    return run


rates = {
    "steps": steps,
    "single_steps_per_s": best_of(3, single),
    f"vector{num_envs}_threads1_steps_per_s": best_of(3, vector(1)),
    f"vector{num_envs}_threads2_steps_per_s": best_of(3, vector(2)),
}
if "SOFTQ_FIT" in os.environ:
    rates["surrogate_vector1_steps_per_s"] = best_of(3, surrogate(1))
    rates["surrogate_vector64_steps_per_s"] = best_of(3, surrogate(64))
print(json.dumps(rates))
