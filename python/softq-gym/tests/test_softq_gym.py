"""Tests of the Gymnasium binding (run by .ci/run after `pip install` of the wheel):

- Gymnasium's environment checker passes;
- the expert trot driven from Python walks the same trace, bit for bit, as the Rust `evaluate`
  stage (`softq run experiments/expert_walk.toml --profile quick`, whose trace is passed in
  SOFTQ_EXPERT_TRACE);
- a seeded random-action rollout repeats bit for bit, and another seed gives other noise;
- bad options raise a ValueError naming the option;
- the registered ids (``softq_gym/SoftQ-v0``, ``softq_gym/SoftQSurrogate-v0``) carry the
  paper's 100-step limit, truncate through ``TimeLimit`` alone and take every option;
- the packaged robot loads from any folder (scripts/python-test.sh runs these tests from a
  folder outside the repository, on the installed wheel);
- the action rule: an action outside the box is clipped before the robot, the reward and the
  observation see it;
- the vector environment gives each environment the bits it gives alone, threads or not, and
  autoresets as Gymnasium 1.x's NEXT_STEP mode says.

Run: python -m unittest discover -s python/softq-gym/tests (SOFTQ_EXPERT_TRACE, SOFTQ_FIT,
SOFTQ_FIT_DATA and SOFTQ_AGENT set as scripts/python-test.sh sets them).
"""

import csv
import os
import unittest
import warnings

import gymnasium
import numpy as np
from gymnasium.utils.env_checker import check_env

import softq_gym


def unbounded_only():
    """Inside ``warnings.catch_warnings()``: every warning is an error but the checker's one
    about an unbounded Box observation space."""
    warnings.simplefilter("error")
    warnings.filterwarnings("ignore", message=r".*Box observation space (minimum|maximum) value is -?infinity")


def rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs.tobytes()]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs.tobytes(), np.float64(r).tobytes(), term, trunc))
        if term or trunc:
            break
    return out


class SoftQTest(unittest.TestCase):
    def test_the_environment_checker_passes(self):
        with warnings.catch_warnings():
            # Only the checker's warning that the observation is unbounded (noisy velocities
            # and forces are) is silenced; any other warning fails.
            unbounded_only()
            check_env(softq_gym.SoftQ(), skip_render_check=True)
            check_env(softq_gym.SoftQ(action_space="motors12"), skip_render_check=True)

    def test_rgb_array_frames_draw_the_robot_and_pass_the_checker(self):
        with warnings.catch_warnings():
            unbounded_only()
            check_env(gymnasium.make("softq_gym/SoftQ-v0", render_mode="rgb_array").unwrapped)
        env = gymnasium.make("softq_gym/SoftQ-v0", render_mode="rgb_array", render_size=(200, 120))
        self.assertEqual(env.metadata["render_fps"], 20)
        env.reset(seed=3)
        first = env.render()
        self.assertEqual(first.shape, (120, 200, 3))
        self.assertEqual(first.dtype, np.uint8)
        # Not a blank frame: the robot and the ground are drawn on white.
        self.assertTrue((first != 255).any() and (first == 255).any())
        for _ in range(20):
            env.step(np.array([1.0, 0.0, 1.0, 0.0]))
        self.assertFalse(np.array_equal(env.render(), first), "the legs moved")
        self.assertIsNone(softq_gym.SoftQ().render())
        with self.assertRaisesRegex(ValueError, "render_mode"):
            softq_gym.SoftQ(render_mode="human")
        with self.assertRaisesRegex(ValueError, "render_size"):
            softq_gym.SoftQ(render_mode="rgb_array", render_size=(8, 8))

    def test_the_registered_ids_carry_the_limit_and_every_option(self):
        env = gymnasium.make("softq_gym/SoftQ-v0", v_ref=0.3, noise=False)
        self.assertEqual(env.spec.max_episode_steps, 100)
        self.assertEqual(env.unwrapped._core.ts, 0.05)
        self.assertEqual(env.metadata["render_fps"], 20)
        env.reset(seed=0)
        steps, truncated = 0, False
        while not truncated:
            _, _, terminated, truncated, info = env.step(softq_gym.expert_action(steps * 0.05))
            steps += 1
            self.assertFalse(terminated)
        self.assertEqual(steps, 100)
        self.assertAlmostEqual(info["metrics"]["speed_m_s"], 0.091, places=3)
        # The limit is TimeLimit's alone: a longer one is honoured, not lost to an inner cap.
        env = gymnasium.make("softq_gym/SoftQ-v0", max_episode_steps=150, noise=False)
        self.assertEqual(env.spec.max_episode_steps, 150)
        env.reset(seed=0)
        steps, truncated = 0, False
        while not truncated:
            _, _, _, truncated, _ = env.step(softq_gym.expert_action(steps * 0.05))
            steps += 1
        self.assertEqual(steps, 150)
        with warnings.catch_warnings():
            unbounded_only()
            check_env(gymnasium.make("softq_gym/SoftQ-v0").unwrapped, skip_render_check=True)

    def test_the_packaged_robot_is_the_repository_robot(self):
        # The tests run from a folder outside the repository: no robots/softq.toml here.
        self.assertFalse(os.path.exists("robots/softq.toml"))
        self.assertIn("[servo]", softq_gym.PACKAGED_ROBOT)
        self.assertIsNone(softq_gym.default_robot())
        rng = np.random.default_rng(5)
        actions = rng.uniform(0.0, 1.0, size=(10, 4))
        a = rollout(softq_gym.SoftQ(max_steps=10), 3, actions)
        repo_robot = os.environ.get("SOFTQ_REPO_ROBOT")
        if repo_robot:
            b = rollout(softq_gym.SoftQ(robot=repo_robot, max_steps=10), 3, actions)
            self.assertEqual(a, b, "the packaged robot steps as the repository's file")

    def test_an_action_outside_the_box_is_clipped_before_anything_sees_it(self):
        rng = np.random.default_rng(9)
        raw = rng.uniform(-0.5, 1.5, size=(12, 4))
        clipped = np.clip(raw, 0.0, 1.0)
        env = softq_gym.SoftQ(max_steps=12)
        a = rollout(env, 4, raw)
        b = rollout(softq_gym.SoftQ(max_steps=12), 4, clipped)
        self.assertEqual(a, b, "reward, observation and robot see the clipped action")
        env.reset(seed=0)
        _, _, _, _, info = env.step(np.array([2.0, -1.0, 0.5, 1.0]))
        self.assertEqual(info["action"], [1.0, 0.0, 0.5, 1.0])
        with self.assertRaises(ValueError):
            env.step(np.array([np.nan, 0.0, 0.0, 0.0]))

    def test_the_vector_env_is_each_env_alone_bit_for_bit(self):
        n, steps = 3, 25
        rng = np.random.default_rng(2)
        actions = rng.uniform(0.0, 1.0, size=(steps, n, 4))
        singles = []
        for i in range(n):
            env = softq_gym.SoftQ(max_steps=10)
            obs, _ = env.reset(seed=40 + i)
            out = [obs.tobytes()]
            ended = False
            for t in range(steps):
                if ended:
                    obs, _ = env.reset()
                    out.append((obs.tobytes(), 0.0, False, False))
                    ended = False
                    continue
                obs, r, term, trunc, _ = env.step(actions[t, i])
                out.append((obs.tobytes(), r, term, trunc))
                ended = term or trunc
            singles.append(out)
        for threads in (1, 2):
            vec = softq_gym.SoftQVector(num_envs=n, threads=threads, max_steps=10)
            obs, _ = vec.reset(seed=40)
            got = [[obs[i].tobytes()] for i in range(n)]
            for t in range(steps):
                obs, r, term, trunc, _ = vec.step(actions[t])
                for i in range(n):
                    got[i].append((obs[i].tobytes(), float(r[i]), bool(term[i]), bool(trunc[i])))
            vec.close()
            # Episodes after an autoreset draw their seed from each env's generator, which the
            # vector seeds as reset(seed=40 + i) seeds it: the same bits throughout.
            self.assertEqual(got, singles, f"threads={threads}")
        vec = gymnasium.make_vec("softq_gym/SoftQ-v0", num_envs=2, vectorization_mode="vector_entry_point")
        obs, _ = vec.reset(seed=0)
        self.assertEqual(obs.shape, (2, 14))
        vec.close()

    def test_the_expert_trot_walks_the_evaluate_stage_trace_bit_for_bit(self):
        path = os.environ.get("SOFTQ_EXPERT_TRACE")
        if not path:
            self.skipTest("SOFTQ_EXPERT_TRACE not set (the quick expert_walk trace.csv)")
        with open(path) as f:
            rows = list(csv.DictReader(f))
        # The evaluate stage: training gains, no noise, force observations, 5 s or the
        # profile's duration.
        env = softq_gym.SoftQ(noise=False, max_steps=len(rows) - 1)
        env.reset(seed=0)
        for k in range(1, len(rows)):
            t = (k - 1) * env.ts
            _, _, term, _, info = env.step(softq_gym.expert_action(t))
            row = rows[k]
            got = {
                "t_s": info["t"],
                "x_m": info["position"][0],
                "z_m": info["position"][2],
                "roll_rad": info["rpy"][0],
                "pitch_rad": info["rpy"][1],
                "yaw_rate_rad_s": info["rates"][2],
                "v_x_m_s": info["velocity"][0],
                "v_y_m_s": info["velocity"][1],
                "force_fl_n": info["foot_force"][0],
                "energy_j": info["energy_j"],
                "a_0": info["action"][0],
            }
            for name, value in got.items():
                self.assertEqual(
                    float(row[name]).hex(), float(value).hex(), f"{name} at step {k}"
                )
            self.assertFalse(term)

    def test_a_seeded_random_rollout_repeats_and_another_seed_differs(self):
        rng = np.random.default_rng(7)
        actions = rng.uniform(0.0, 1.0, size=(40, 4))
        env = softq_gym.SoftQ(max_steps=40)
        a = rollout(env, 11, actions)
        b = rollout(softq_gym.SoftQ(max_steps=40), 11, actions)
        self.assertEqual(a, b)
        c = rollout(env, 12, actions)
        self.assertNotEqual(a[0], c[0], "the noise follows the seed")

    def test_the_post_training_prefix_applies_the_expert(self):
        env = softq_gym.SoftQ(expert_steps=3, lateral_penalty=True, eps4=100.0, v_ref=0.3)
        env.reset(seed=0)
        for k in range(5):
            _, _, _, _, info = env.step(np.zeros(4))
            expert = softq_gym.expert_action(k * env.ts)
            if k < 3:
                self.assertTrue(info["expert"])
                self.assertEqual(info["action"], expert)
            else:
                self.assertFalse(info["expert"])
                self.assertEqual(info["action"], [0.0] * 4)
        self.assertEqual(list(info["reward_terms"]), list(softq_gym.GAIT_TERMS))

    def test_bad_options_name_the_option(self):
        cases = {
            "action_space": dict(action_space="motors8"),
            "v_ref": dict(v_ref=0.0),
            "eps4": dict(eps4=-1.0),
            "gains": dict(gains="fast"),
            "robot": dict(robot="/nonexistent/robot.toml"),
            "max_steps": dict(max_steps=0),
            "expert_steps": dict(expert_steps=2, action_space="motors12"),
        }
        for option, kwargs in cases.items():
            with self.assertRaises(ValueError) as e:
                softq_gym.SoftQ(**kwargs)
            self.assertTrue(str(e.exception).startswith(option), str(e.exception))
        env = softq_gym.SoftQ()
        env.reset(seed=0)
        with self.assertRaises(ValueError) as e:
            env.step(np.zeros(3))
        self.assertTrue(str(e.exception).startswith("action"), str(e.exception))


class SoftQSurrogateTest(unittest.TestCase):
    """On a quick fit: SOFTQ_FIT (a DNN `fit` stage's folder) and SOFTQ_FIT_DATA (its
    `collect` stage's folder), as scripts/python-test.sh sets them."""

    def setUp(self):
        self.model = os.environ.get("SOFTQ_FIT")
        self.data = os.environ.get("SOFTQ_FIT_DATA")
        if not (self.model and self.data):
            self.skipTest("SOFTQ_FIT / SOFTQ_FIT_DATA not set")

    def test_it_starts_at_the_collections_s0_and_passes_the_checker(self):
        with open(os.path.join(self.data, "initial.csv")) as f:
            s0 = [float(v) for v in next(csv.DictReader(f)).values()]
        env = softq_gym.SoftQSurrogate(self.model, self.data, noise=False)
        obs, _ = env.reset(seed=0)
        # s0 is stored as observed (normalised); the rest action follows it.
        self.assertEqual([v.hex() for v in obs[:10]], [v.hex() for v in s0])
        self.assertEqual(list(obs[10:]), [0.5, 0.0, 0.5, 0.0])
        with warnings.catch_warnings():
            unbounded_only()
            check_env(softq_gym.SoftQSurrogate(self.model, self.data), skip_render_check=True)

    def test_a_seeded_rollout_repeats(self):
        rng = np.random.default_rng(3)
        actions = rng.uniform(0.0, 1.0, size=(30, 4))
        a = rollout(softq_gym.SoftQSurrogate(self.model, self.data, max_steps=30), 5, actions)
        b = rollout(softq_gym.SoftQSurrogate(self.model, self.data, max_steps=30), 5, actions)
        self.assertEqual(a, b)

    def test_it_is_registered_with_the_limit(self):
        env = gymnasium.make("softq_gym/SoftQSurrogate-v0", model=self.model, data=self.data)
        self.assertEqual(env.spec.max_episode_steps, 100)
        env.reset(seed=0)
        steps, done = 0, False
        while not done:
            _, _, terminated, truncated, _ = env.step(np.full(4, 0.5))
            steps += 1
            done = terminated or truncated
        self.assertLessEqual(steps, 100)

    def test_the_batched_vector_is_each_surrogate_alone_bit_for_bit(self):
        n, steps = 3, 12
        vec = softq_gym.SoftQSurrogateVector(self.model, self.data, num_envs=n, max_steps=5)
        singles = [softq_gym.SoftQSurrogate(self.model, self.data, max_steps=5) for _ in range(n)]
        rng = np.random.default_rng(7)
        actions = rng.uniform(-0.2, 1.2, size=(steps, n, 4))
        obs, _ = vec.reset(seed=[11, 12, 13])
        single_obs = [e.reset(seed=11 + i)[0] for i, e in enumerate(singles)]
        np.testing.assert_array_equal(obs, np.stack(single_obs))
        # Each environment's first episode is compared step by step with its single twin; the
        # step after it ends is the autoreset (reward 0), from a seed of the vector's own.
        state = ["same"] * n
        for k in range(steps):
            obs, rewards, terminated, truncated, _ = vec.step(actions[k])
            for i, e in enumerate(singles):
                if state[i] == "ended":
                    self.assertEqual(rewards[i], 0.0)
                    self.assertFalse(terminated[i] or truncated[i])
                    state[i] = "restarted"
                elif state[i] == "same":
                    o, r, term, trunc, _ = e.step(actions[k][i])
                    np.testing.assert_array_equal(obs[i], o)
                    self.assertEqual(rewards[i], r)
                    self.assertEqual((terminated[i], truncated[i]), (term, trunc))
                    if term or trunc:
                        state[i] = "ended"
        self.assertEqual(state, ["restarted"] * n, "every first episode ended (max_steps 5)")
        made = gymnasium.make_vec(
            "softq_gym/SoftQSurrogate-v0",
            num_envs=2,
            vectorization_mode="vector_entry_point",
            model=self.model,
            data=self.data,
        )
        self.assertIsInstance(made, softq_gym.SoftQSurrogateVector)
        self.assertEqual(made.max_steps, 100)

    def test_a_missing_model_names_the_option(self):
        with self.assertRaises(ValueError) as e:
            softq_gym.SoftQSurrogate("/nonexistent", self.data)
        self.assertTrue(str(e.exception).startswith("model"), str(e.exception))


if __name__ == "__main__":
    unittest.main()
