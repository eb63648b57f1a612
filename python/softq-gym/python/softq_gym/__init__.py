"""The SoftQ soft quadruped (Niu, Tan, Feng) as a Gymnasium environment.

``SoftQ`` is softq's deterministic rapier3d simulator with the paper's eq. 12 reward and the
observation softq's ``train`` stage gives its agents; the same seed and actions give the same
bits as the Rust environment. The robot file (``robots/softq.toml``) is compiled into the
package, so an installed wheel works from any folder; ``robot=`` takes any other robot file.

Registered ids (episodes of 100 steps = the paper's 5 s, truncated by Gymnasium's
``TimeLimit`` only; every constructor option passes through ``make``)::

    gymnasium.make("softq_gym/SoftQ-v0", v_ref=0.3)
    gymnasium.make("softq_gym/SoftQSurrogate-v0", model=".../fit/<hash>", data=".../collect/<hash>")
    gymnasium.make_vec("softq_gym/SoftQ-v0", num_envs=4, vectorization_mode="vector_entry_point")

Seeding: ``reset(seed=s)`` seeds the observation noise as softq's ``Env::reset(s)`` does. With
``noise=False`` the simulator is deterministic and every episode of the same actions is the
same, whatever the seed.

Actions: an action outside the box [0, 1]^n is clipped to it before the robot, the reward and
the observation see it (``info["action"]`` is what was executed); a non-finite one is an error.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from ._softq import GAIT_TERMS, PACKAGED_ROBOT, SoftqCore, SurrogateBatchCore, __version__, expert_action

__all__ = [
    "SoftQ",
    "SoftQSurrogate",
    "SoftQVector",
    "SoftQSurrogateVector",
    "expert_action",
    "GAIT_TERMS",
    "PACKAGED_ROBOT",
    "default_robot",
    "__version__",
]


def default_robot() -> Optional[str]:
    """The robot file used when ``robot`` is not given: the ``SOFTQ_ROBOT`` environment
    variable if set, else ``None``, the packaged ``robots/softq.toml`` (``PACKAGED_ROBOT``)."""
    return os.environ.get("SOFTQ_ROBOT") or None


def _metrics(core: SoftqCore) -> dict:
    """The core's metrics of the episode so far, an undefined one (NaN: a swing period
    before a full stride, say) as ``None``."""
    return {k: (None if isinstance(v, float) and v != v else v) for k, v in core.metrics().items()}


def _spaces(core: Any, appended: bool) -> Tuple[gym.spaces.Box, gym.spaces.Box]:
    """The observation and action boxes of a core: the sensed state (attitude, velocities,
    forces, with Gaussian noise) is unbounded; the appended previous action is in the action
    box [0, 1]^action_dim."""
    low = np.full(core.obs_dim, -np.inf)
    high = np.full(core.obs_dim, np.inf)
    if appended:
        low[-core.action_dim :] = 0.0
        high[-core.action_dim :] = 1.0
    observation = gym.spaces.Box(low, high, dtype=np.float64)
    action = gym.spaces.Box(0.0, 1.0, shape=(core.action_dim,), dtype=np.float64)
    return observation, action


class _Episodic(gym.Env):
    """Gymnasium's side of a core: spaces, seeding, the episode's metrics at its end."""

    metadata = {"render_modes": [], "render_fps": 20}

    def _setup(self, core: SoftqCore, max_steps: Optional[int], appended: bool) -> None:
        if max_steps is not None and (not isinstance(max_steps, int) or max_steps < 1):
            raise ValueError(f"max_steps: expected a whole number >= 1 or None, found {max_steps!r}")
        self._core = core
        self.max_steps = max_steps
        self.observation_space, self.action_space = _spaces(core, appended)
        self.ts = core.ts
        # One control step every T_s: real time is 1 / T_s frames per second.
        self.metadata = dict(self.metadata, render_fps=round(1.0 / core.ts))
        self._steps = 0


    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(0, 2**63 - 1))
        if seed < 0:
            raise ValueError(f"seed: expected a whole number >= 0, found {seed}")
        self._steps = 0
        obs = np.asarray(self._core.reset(int(seed)), dtype=np.float64)
        return obs, {}

    def step(self, action: Any):
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        obs, reward, terminated, info = self._core.step(a.tolist())
        self._steps += 1
        truncated = (
            (not terminated) and self.max_steps is not None and self._steps >= self.max_steps
        )
        # Without max_steps (through gymnasium.make) the env does not know where TimeLimit
        # cuts the episode: every step carries the metrics of the episode so far.
        if terminated or truncated or self.max_steps is None:
            info["metrics"] = _metrics(self._core)
        return np.asarray(obs, dtype=np.float64), float(reward), bool(terminated), truncated, info


def _render_size(size: Any) -> Tuple[int, int]:
    """(width, height) of rendered frames, each a whole number from 16 to 4096."""
    try:
        w, h = size
    except (TypeError, ValueError):
        raise ValueError(f"render_size: expected (width, height), found {size!r}") from None
    for v in (w, h):
        if not isinstance(v, int) or not 16 <= v <= 4096:
            raise ValueError(f"render_size: expected whole numbers from 16 to 4096, found {size!r}")
    return int(w), int(h)


class SoftQ(_Episodic):
    """The simulated SoftQ, one control step every T_s = 0.05 s.

    Observation: roll, pitch, yaw, v_x, v_y, v_z (heading frame), four foot forces (or binary
    contacts), each times its normalisation gain [S], with the paper's training noise when
    ``noise``; then the previous action when ``append_last_action`` (the rest action after a
    reset). Actions in [0, 1]^4 (``trot4``: bend and compression of the two diagonal pairs) or
    [0, 1]^12 (``motors12``: three tendons per leg); outside the box they are clipped.

    Reward: eq. 12 at ``v_ref`` with ``eps4`` (100 in post-training) and, with
    ``lateral_penalty``, the -v_y^2 term of the post-training model; its terms are in
    ``info["reward_terms"]``. ``terminated`` when a termination rule fires (roll, pitch, bend;
    ``info["termination"]``). ``max_steps`` (100, the paper's 5 s, when constructed directly;
    ``None`` through ``gymnasium.make``, whose ``TimeLimit`` truncates) ends an episode with
    ``truncated``. ``expert_steps``: the expert trot drives the first steps of every episode,
    as in post-training (32) [P, S]. At the end of an episode ``info["metrics"]`` holds the
    paper's evaluation metrics of it (speed, stability, COT, swing period); without
    ``max_steps`` every step's info holds those of the episode so far.

    ``render_mode="rgb_array"``: ``render()`` draws the robot from its side (see ``render``),
    ``render_fps`` = 1 / T_s (20).

    ``reset(seed=s)`` seeds the observation noise as softq's ``Env::reset(s)`` does; without a
    seed, one is drawn from the environment's generator. With ``noise=False`` every episode of
    the same actions is the same.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        robot: Optional[str] = None,
        action_space: str = "trot4",
        noise: bool = True,
        binary_contacts: bool = False,
        append_last_action: bool = True,
        expert_steps: int = 0,
        v_ref: float = 0.2,
        eps4: float = 10.0,
        lateral_penalty: bool = False,
        max_steps: Optional[int] = 100,
        gains: str = "training",
        render_mode: Optional[str] = None,
        render_size: Tuple[int, int] = (480, 320),
    ):
        if not isinstance(expert_steps, int) or expert_steps < 0:
            raise ValueError(f"expert_steps: expected a whole number >= 0, found {expert_steps!r}")
        core = SoftqCore(
            robot if robot is not None else default_robot(),
            action_space=action_space,
            noise=bool(noise),
            binary_contacts=bool(binary_contacts),
            append_last_action=bool(append_last_action),
            expert_steps=expert_steps,
            v_ref=float(v_ref),
            eps4=float(eps4),
            lateral_penalty=bool(lateral_penalty),
            gains=gains,
        )
        self._setup(core, max_steps, bool(append_last_action))
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: expected one of {self.metadata['render_modes']} or None, found {render_mode!r}"
            )
        self.render_mode = render_mode
        self.render_size = _render_size(render_size)

    def metrics(self) -> dict:
        """The evaluation metrics of the episode so far (see the class doc)."""
        return _metrics(self._core)

    def render(self) -> Optional[np.ndarray]:
        """With ``render_mode="rgb_array"``: the robot now, seen from its side (forward x
        against height, the body and the four legs, the ground; the view follows the body), as
        the report's skeleton figure draws it: a ``(height, width, 3)`` ``uint8`` array of
        ``render_size`` (default 480 x 320). Without a render mode: ``None``."""
        if self.render_mode != "rgb_array":
            return None
        w, h = self.render_size
        rgb = self._core.render_rgb(w, h)
        return np.frombuffer(rgb, dtype=np.uint8).reshape(h, w, 3).copy()


class SoftQSurrogate(_Episodic):
    """A fitted surrogate of softq (a ``fit`` stage's folder under ``results/cache/fit``) as the
    MBRL ``train`` stage steps it: from the s0 of the collection it was fitted on (``data``, a
    ``collect`` stage's folder), with that collection's robot file (``robot``: its T_s and
    noise variances; the packaged one by default), the trot action space, eq. 12 and the same
    observation as ``SoftQ``. ``info`` has the reward terms and the predicted attitude, rates,
    velocity and forces; a learned model has no body, so no position, power or metrics."""

    def __init__(
        self,
        model: str,
        data: str,
        robot: Optional[str] = None,
        noise: bool = True,
        append_last_action: bool = True,
        v_ref: float = 0.2,
        eps4: float = 10.0,
        lateral_penalty: bool = False,
        max_steps: Optional[int] = 100,
    ):
        core = SoftqCore.surrogate(
            model,
            data,
            robot if robot is not None else default_robot(),
            noise=bool(noise),
            append_last_action=bool(append_last_action),
            v_ref=float(v_ref),
            eps4=float(eps4),
            lateral_penalty=bool(lateral_penalty),
        )
        self._setup(core, max_steps, bool(append_last_action))


def _vector_limits(num_envs: Any, max_steps: Optional[int], max_episode_steps: Optional[int]) -> int:
    """Checks a vector's size and returns the episode limit of each of its environments.
    `make_vec` passes the registered kwargs and limit (max_steps None, max_episode_steps 100 or
    the caller's): each environment truncates itself at that limit."""
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs: expected a whole number >= 1, found {num_envs!r}")
    if max_steps is None:
        max_steps = 100 if max_episode_steps is None else max_episode_steps
    if not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps: expected a whole number >= 1, found {max_steps!r}")
    return max_steps


def _vector_seeds(seed: Optional[Union[int, Sequence[int]]], num_envs: int) -> List[Optional[int]]:
    """One seed an environment: s + i for ``seed=s``, the list as given, or ``None`` each."""
    if seed is None:
        return [None] * num_envs
    if isinstance(seed, int):
        return [seed + i for i in range(num_envs)]
    seeds = [int(s) for s in seed]
    if len(seeds) != num_envs:
        raise ValueError(f"seed: expected {num_envs} seeds, found {len(seeds)}")
    return seeds


class SoftQVector(VectorEnv):
    """``num_envs`` simulated SoftQs stepped as one batch (Gymnasium 1.x's ``VectorEnv``),
    each on a thread of its own (``threads``, default the cores): the Rust cores step with
    the GIL released, so the environments run side by side, and each gives the bits it gives
    alone. Autoreset as Gymnasium 1.x's default (``NEXT_STEP``): the step after an episode
    ended resets that environment and returns its first observation with reward 0.

    ``reset(seed=s)`` seeds environment i with s + i (or ``seed=[s0, s1, ...]``, one each).
    Options as ``SoftQ``'s; ``max_steps`` (100) truncates each environment's episodes.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        threads: Optional[int] = None,
        max_steps: Optional[int] = 100,
        max_episode_steps: Optional[int] = None,
        **options,
    ):
        max_steps = _vector_limits(num_envs, max_steps, max_episode_steps)
        self.envs = [SoftQ(max_steps=max_steps, **options) for _ in range(num_envs)]
        self.num_envs = num_envs
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self._pool = ThreadPoolExecutor(max_workers=threads or os.cpu_count() or 1)
        self._ended = np.zeros(num_envs, dtype=bool)

    def reset(self, *, seed: Optional[Union[int, Sequence[int]]] = None, options: Optional[dict] = None):
        seeds = _vector_seeds(seed, self.num_envs)
        results = list(self._pool.map(lambda e_s: e_s[0].reset(seed=e_s[1]), zip(self.envs, seeds)))
        self._ended[:] = False
        obs = np.stack([r[0] for r in results])
        return obs, {}

    def _one(self, i: int, action: np.ndarray) -> Tuple[np.ndarray, float, bool, bool, Dict[str, Any]]:
        env = self.envs[i]
        if self._ended[i]:
            obs, info = env.reset()
            return obs, 0.0, False, False, info
        return env.step(action)

    def step(self, actions: Any):
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)
        results = list(self._pool.map(lambda i: self._one(i, actions[i]), range(self.num_envs)))
        obs = np.stack([r[0] for r in results])
        rewards = np.array([r[1] for r in results], dtype=np.float64)
        terminated = np.array([r[2] for r in results], dtype=bool)
        truncated = np.array([r[3] for r in results], dtype=bool)
        self._ended = terminated | truncated
        infos: Dict[str, Any] = {}
        for i, r in enumerate(results):
            infos = self._add_info(infos, r[4], i)
        return obs, rewards, terminated, truncated, infos

    def close_extras(self, **kwargs) -> None:
        self._pool.shutdown(wait=True)


class SoftQSurrogateVector(VectorEnv):
    """``num_envs`` surrogates (``SoftQSurrogate``'s) stepped by one network call per step
    (softq's ``SurrogateBatch``: in Rust about 1700 times the simulator's steps per second),
    each environment giving the bits it gives alone with the same seed and actions. Autoreset
    ``NEXT_STEP``: the step after an episode ended resets that environment (its action is not
    used) and returns its first observation with reward 0. ``reset(seed=s)`` seeds environment
    i with s + i (or ``seed=[s0, s1, ...]``); the seeds of later autoresets are drawn from a
    generator seeded by that reset. ``info`` is empty (a learned model has no body to
    measure); ``max_steps`` (100) truncates each environment's episodes."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        model: str,
        data: str,
        num_envs: int = 1,
        robot: Optional[str] = None,
        noise: bool = True,
        append_last_action: bool = True,
        v_ref: float = 0.2,
        eps4: float = 10.0,
        lateral_penalty: bool = False,
        max_steps: Optional[int] = 100,
        max_episode_steps: Optional[int] = None,
    ):
        max_steps = _vector_limits(num_envs, max_steps, max_episode_steps)
        self._core = SurrogateBatchCore(
            model,
            data,
            num_envs,
            robot if robot is not None else default_robot(),
            noise=bool(noise),
            append_last_action=bool(append_last_action),
            v_ref=float(v_ref),
            eps4=float(eps4),
            lateral_penalty=bool(lateral_penalty),
        )
        self.num_envs = num_envs
        self.max_steps = max_steps
        self.single_observation_space, self.single_action_space = _spaces(
            self._core, bool(append_last_action)
        )
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self._steps = np.zeros(num_envs, dtype=np.int64)
        self._ended = np.zeros(num_envs, dtype=bool)
        self._seeds = np.random.default_rng()

    def reset(self, *, seed: Optional[Union[int, Sequence[int]]] = None, options: Optional[dict] = None):
        if seed is None:
            seeds = [int(d) for d in self._seeds.integers(0, 2**63 - 1, size=self.num_envs)]
        else:
            seeds = [int(s) for s in _vector_seeds(seed, self.num_envs)]
            if any(s < 0 for s in seeds):
                raise ValueError(f"seed: expected whole numbers >= 0, found {seeds}")
            self._seeds = np.random.default_rng(seeds)
        obs = np.stack([np.asarray(self._core.reset_lane(i, s)) for i, s in enumerate(seeds)])
        self._steps[:] = 0
        self._ended[:] = False
        return obs, {}

    def step(self, actions: Any):
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)
        obs, rewards, terminated = self._core.step_all(actions.tolist())
        obs = np.asarray(obs, dtype=np.float64)
        rewards = np.asarray(rewards, dtype=np.float64)
        terminated = np.asarray(terminated, dtype=bool)
        self._steps += 1
        truncated = ~terminated & (self._steps >= self.max_steps)
        # Environments whose episode ended at the last step start again instead.
        for i in np.flatnonzero(self._ended):
            obs[i] = self._core.reset_lane(int(i), int(self._seeds.integers(0, 2**63 - 1)))
            rewards[i] = 0.0
            terminated[i] = False
            truncated[i] = False
            self._steps[i] = 0
        self._ended = terminated | truncated
        return obs, rewards, terminated, truncated, {}


# Episodes end at 100 steps (5 s at T_s = 0.05 s [P] Table 2) through TimeLimit alone.
gym.register(
    id="softq_gym/SoftQ-v0",
    entry_point="softq_gym:SoftQ",
    vector_entry_point="softq_gym:SoftQVector",
    max_episode_steps=100,
    kwargs={"max_steps": None},
)
gym.register(
    id="softq_gym/SoftQSurrogate-v0",
    entry_point="softq_gym:SoftQSurrogate",
    vector_entry_point="softq_gym:SoftQSurrogateVector",
    max_episode_steps=100,
    kwargs={"max_steps": None},
)
