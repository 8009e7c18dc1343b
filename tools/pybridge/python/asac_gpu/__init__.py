"""asac_gpu: Python bridge of the asac-gpu crate (built with maturin from tools/pybridge).

* :class:`VectorEnv` -- a ``gymnasium.vector.VectorEnv`` over the native env pool (N Gymnasium-v5
  MuJoCo envs stepped in lockstep on Rust threads, same-step auto-reset).
* :class:`Learner` -- the crate's SAC / Averaged-SAC learner (CPU or wgpu backend) loaded from
  named float32 arrays, running one gradient step and reporting its batch, noise, losses,
  gradients and new parameters, for reference checks.

Build / install into the reference venv: ``tools/setup.sh`` (or, by hand,
``VIRTUAL_ENV=$PWD/.deps/venv .deps/venv/bin/maturin develop --release -m tools/pybridge/Cargo.toml``).
"""

from __future__ import annotations

import json
import numbers
from typing import Any

import numpy as np

import gymnasium
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from . import _native

__all__ = ["VectorEnv", "Learner", "tasks", "assets_dir", "minibatch_indices", "update_noise", "MAX_EPISODE_STEPS"]

MAX_EPISODE_STEPS: int = _native.MAX_EPISODE_STEPS
minibatch_indices = _native.minibatch_indices
update_noise = _native.update_noise


def tasks() -> list[dict]:
    """The registered tasks: dicts with id, obs_dim, act_dim, frame_skip, xml."""
    return _native.tasks()


def assets_dir() -> str:
    """The directory of the Gymnasium 1.4.0 MJCF files the envs load (sha256-verified)."""
    return _native.assets_dir()


def _check_seed(seed: Any, what: str = "seed") -> int:
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise ValueError(f"{what} must be an int in [0, 2**64), got {seed!r}")
    seed = int(seed)
    if not 0 <= seed < 2**64:
        raise ValueError(f"{what} must be an int in [0, 2**64), got {seed}")
    return seed


def _check_index(i: Any, n: int) -> int:
    if isinstance(i, bool) or not isinstance(i, numbers.Integral):
        raise IndexError(f"env index must be an int in [0, {n}), got {i!r}")
    i = int(i)
    if not 0 <= i < n:
        raise IndexError(f"env index {i} is out of range for a VectorEnv of {n} envs (valid: 0..={n - 1})")
    return i


def _as_f64_vector(x: Any, what: str) -> np.ndarray:
    try:
        a = np.asarray(x)
    except Exception as e:  # ragged lists and the like
        raise ValueError(f"{what} must be a 1-D array of floats: {e}") from None
    if a.dtype.kind not in "iuf":
        raise ValueError(f"{what} must be a 1-D array of real numbers, got dtype {a.dtype}")
    if a.ndim != 1:
        raise ValueError(f"{what} must be 1-D, got shape {a.shape}")
    return np.ascontiguousarray(a, dtype=np.float64)


class VectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` native copies of a Gymnasium-v5 MuJoCo task, stepped in lockstep.

    Gymnasium's VectorEnv API with same-step autoreset (``metadata["autoreset_mode"] =
    AutoresetMode.SAME_STEP``): when env ``i`` terminates or truncates in a step, that step returns
    the first observation of its next episode in ``obs[i]`` and the observation it ended with in
    ``infos["final_obs"][i]`` (an object array, ``None`` for the envs that did not end), with the
    mask ``infos["_final_obs"]``, exactly as ``gymnasium.vector.SyncVectorEnv(...,
    autoreset_mode=AutoresetMode.SAME_STEP)`` reports it. A step that raised a MuJoCo instability
    warning is reported as truncated with ``infos["unstable"]`` / ``infos["_unstable"]`` set, and the
    env is reset.

    Observations and rewards are float64, computed exactly as Gymnasium 1.4.0 computes them.
    Actions are ``(num_envs, act_dim)``: float64 actions reach MuJoCo unrounded (float64 parity with
    ``gymnasium.make``), float32 ones are widened exactly, integer ones converted to float64. They
    are never clipped (MuJoCo clamps ctrl to ctrlrange, as in Gymnasium); non-finite actions raise
    ``ValueError`` and change nothing.

    Seeding: env ``i`` resets from the counter-based RNG stream ``(seed, ENV_RESET + i)``;
    ``reset(seed=s)`` restarts every stream at seed ``s``, ``reset()`` with no seed restarts them at
    the constructor's seed the first time and continues them afterwards. (These are the crate's
    streams, not NumPy's: the initial states differ from ``gymnasium.make(id).reset(seed=s)``; copy
    states with :meth:`get_state` / :meth:`set_state` to compare.)

    Every call returns fresh arrays (one copy of each native slab); nothing returned is reused.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, env_id: str, num_envs: int, seed: int = 0, threads: int | None = None):
        if not isinstance(env_id, str):
            raise ValueError(f"env_id must be a str, got {env_id!r}")
        if isinstance(num_envs, bool) or not isinstance(num_envs, numbers.Integral):
            raise ValueError(f"num_envs must be an int, got {num_envs!r}")
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, numbers.Integral)):
            raise ValueError(f"threads must be None or an int, got {threads!r}")
        seed = _check_seed(seed)
        self._pool = _native.Pool(env_id, int(num_envs), seed, None if threads is None else int(threads))
        self._seed = seed
        self._reset_once = False
        self.env_id = env_id
        self.num_envs = self._pool.num_envs
        lo, hi = self._pool.ctrl_range
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (self._pool.obs_dim,), np.float64)
        # Gymnasium's MujocoEnv: Box(ctrlrange low, high, float32).
        self.single_action_space = spaces.Box(lo.astype(np.float32), hi.astype(np.float32), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

    # -- Gymnasium API ----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset every env; returns ``(obs (num_envs, obs_dim) float64, {})``."""
        self._check_open()
        if options:
            raise ValueError(f"VectorEnv.reset takes no options, got {options!r}")
        if seed is not None:
            seed = _check_seed(seed)
        elif not self._reset_once:
            seed = self._seed
        super().reset(seed=seed)
        self._reset_once = True
        return self._pool.reset(seed), {}

    def step(self, actions):
        """One lockstep step: ``(obs, rewards, terminations, truncations, infos)``."""
        self._check_open()
        a = self._as_actions(actions)
        if a.dtype == np.float32:
            obs, rew, term, trunc, unstable, final = self._pool.step_f32(a)
        else:
            obs, rew, term, trunc, unstable, final = self._pool.step_f64(a)
        infos: dict[str, Any] = {}
        if final is not None:
            done = term | trunc
            fo = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                fo[i] = final[i]
            infos["final_obs"] = fo
            infos["_final_obs"] = done
        if unstable.any():
            infos["unstable"] = unstable
            infos["_unstable"] = unstable.copy()
        return obs, rew, term, trunc, infos

    def close_extras(self, **kwargs: Any) -> None:
        self._pool = None

    # -- extras -----------------------------------------------------------------------------
    def get_state(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """``(qpos, qvel)`` of env ``i`` (float64 copies)."""
        self._check_open()
        return self._pool.get_state(_check_index(i, self.num_envs))

    def set_state(self, i: int, qpos, qvel) -> np.ndarray:
        """Gymnasium's ``env.unwrapped.set_state(qpos, qvel)`` on env ``i`` (``mj_forward`` after);
        starts a new episode there (time-limit counter 0). Returns env ``i``'s observation."""
        self._check_open()
        i = _check_index(i, self.num_envs)
        q = _as_f64_vector(qpos, "qpos")
        v = _as_f64_vector(qvel, "qvel")
        return self._pool.set_state(i, q, v)

    def get_integration_state(self, i: int) -> np.ndarray:
        """Env ``i``'s ``mj_getState(mjSTATE_INTEGRATION)`` vector (for ``mujoco.mj_setState``)."""
        self._check_open()
        return self._pool.get_integration_state(_check_index(i, self.num_envs))

    def observations(self) -> np.ndarray:
        """The current observations (a copy)."""
        self._check_open()
        return self._pool.observations()

    def episode_stats(self) -> tuple[np.ndarray, np.ndarray]:
        """Return and length of each env's running episode."""
        self._check_open()
        return self._pool.episode_stats()

    @property
    def instabilities(self) -> int:
        self._check_open()
        return self._pool.instabilities()

    @property
    def xml_path(self) -> str:
        """The MJCF file the envs run (the sha256-checked Gymnasium 1.4.0 asset)."""
        return self._native.xml_path

    @property
    def frame_skip(self) -> int:
        return self._native.frame_skip

    @property
    def dt(self) -> float:
        return self._native.dt

    @property
    def threads(self) -> int:
        return self._native.threads

    @property
    def _native(self):
        self._check_open()
        return self._pool

    def _check_open(self) -> None:
        if self._pool is None:
            raise RuntimeError("this VectorEnv is closed")

    def _as_actions(self, actions) -> np.ndarray:
        try:
            a = np.asarray(actions)
        except Exception as e:
            raise ValueError(f"actions must be an array of shape ({self.num_envs}, {self.single_action_space.shape[0]}): {e}") from None
        want = (self.num_envs, self.single_action_space.shape[0])
        if a.dtype.kind not in "iuf":
            raise ValueError(f"actions must be real numbers (float64, float32 or int), got dtype {a.dtype}")
        if a.shape != want:
            raise ValueError(f"actions must have shape (num_envs, act_dim) = {want} for {self.env_id}, got {a.shape}")
        if a.dtype == np.float16:
            a = a.astype(np.float32)
        elif a.dtype != np.float32:
            a = a.astype(np.float64, copy=False)
        return np.ascontiguousarray(a)

    def __repr__(self) -> str:
        return f"asac_gpu.VectorEnv({self.env_id}, num_envs={self.num_envs})"


class Learner:
    """The crate's Averaged-SAC / SAC learner, for reference checks of one gradient step.

    ``Learner(config, obs_dim, act_dim, seed=0, backend="cpu")``; ``config`` a dict of
    ``LearnerConfig`` fields (missing ones take the crate's defaults, unknown ones raise). The
    parameters start as the crate initialises them; :meth:`state_dict` / :meth:`load_state_dict`
    export and import the whole state (float32 arrays in PyTorch naming, see
    ``Learner::state_tensors``; scalars as a dict). :meth:`gradient_step` runs ``Learner::update``
    once on a replay buffer holding exactly the given transitions and returns what the step used
    and produced.
    """

    def __init__(self, config: dict | None, obs_dim: int, act_dim: int, seed: int = 0, backend: str = "cpu"):
        cfg = {} if config is None else dict(config)
        self._l = _native.Learner(json.dumps(cfg), int(obs_dim), int(act_dim), _check_seed(seed), str(backend))
        self.config: dict = json.loads(self._l.config_json)

    @property
    def backend(self) -> str:
        """The backend's name (``cpu`` or the wgpu adapter)."""
        return self._l.backend

    @property
    def steps(self) -> int:
        return self._l.steps

    @property
    def seed(self) -> int:
        return self._l.seed

    def state_dict(self) -> tuple[dict[str, np.ndarray], dict]:
        tensors, scalars = self._l.state()
        return tensors, json.loads(scalars)

    def load_state_dict(self, tensors: dict[str, np.ndarray], scalars: dict) -> None:
        self._l.load_state({k: np.ascontiguousarray(v, dtype=np.float32) for k, v in tensors.items()}, json.dumps(scalars))

    def grads(self) -> dict[str, np.ndarray]:
        """Gradients of the last step (``{net}.{l}.weight.grad`` …, ``log_alpha.grad``)."""
        return self._l.grads()

    def metrics(self) -> dict:
        """Losses and statistics of the last step (``Learner::metrics``)."""
        return json.loads(self._l.metrics())

    def gradient_step(self, batch: dict[str, np.ndarray]) -> dict[str, Any]:
        """One gradient step on a replay holding exactly ``batch`` (``obs``, ``act``, ``rew``,
        ``next_obs``, ``terminated``; L rows). Returns ``step``, ``indices`` (the minibatch rows of
        the replay), ``eps`` / ``eps2`` (the step's noise), ``metrics`` and ``grads``; the new
        parameters are in :meth:`state_dict`."""
        def f32(name, nd):
            a = np.ascontiguousarray(batch[name], dtype=np.float32)
            if a.ndim != nd:
                raise ValueError(f"batch['{name}'] must be {nd}-D, got shape {a.shape}")
            return a
        missing = {"obs", "act", "rew", "next_obs", "terminated"} - set(batch)
        if missing:
            raise ValueError(f"batch lacks {sorted(missing)}")
        term = np.asarray(batch["terminated"])
        if term.dtype != np.bool_:
            if not np.all((term == 0) | (term == 1)):
                raise ValueError("batch['terminated'] must be bool (or 0/1)")
            term = term.astype(np.bool_)
        if term.ndim != 1:
            raise ValueError(f"batch['terminated'] must be 1-D, got shape {term.shape}")
        out = self._l.gradient_step(f32("obs", 2), f32("act", 2), f32("rew", 1), f32("next_obs", 2), np.ascontiguousarray(term))
        out["metrics"] = self.metrics()
        out["grads"] = self.grads()
        return out
