"""A thin Stable-Baselines3 adapter: `SB3VecEnv(asac_gpu.VectorEnv(...))` is an SB3 `VecEnv`.

SB3 has its own vectorised-env interface (`step_async` / `step_wait`, `dones`, a list of info
dicts with `terminal_observation` and `TimeLimit.truncated`) and resets finished envs in the
same step, as asac_gpu.VectorEnv does (Gymnasium's SAME_STEP mode), so the adapter only renames:

    from sb3_vec_env import SB3VecEnv            # tools/ on sys.path
    from stable_baselines3 import SAC
    env = SB3VecEnv(asac_gpu.VectorEnv("Hopper-v5", 8, seed=0))
    SAC("MlpPolicy", env).learn(10_000)

Seeding: SB3's `env.seed(s)` makes the next reset use `reset(seed=s)` (env i then draws from the
counter-based stream (s, i); SB3's own convention of seed s + i per env does not apply).
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices


class SB3VecEnv(VecEnv):
    def __init__(self, env):
        self.venv_ = env
        self._actions: np.ndarray | None = None
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)

    # -- the VecEnv interface --------------------------------------------------------------
    def reset(self):
        seeds = getattr(self, "_seeds", None) or [None]
        obs, _ = self.venv_.reset(seed=seeds[0])
        if hasattr(self, "_reset_seeds"):
            self._reset_seeds()
        if hasattr(self, "_reset_options"):
            self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, rew, term, trunc, infos = self.venv_.step(self._actions)
        dones = term | trunc
        out: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            out[i]["terminal_observation"] = infos["final_obs"][i]
            out[i]["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
        return obs, rew, dones, out

    def close(self) -> None:
        self.venv_.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self.venv_, attr_name, None) for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.venv_, attr_name, value)

    def env_method(self, method_name: str, *args, indices: VecEnvIndices = None, **kwargs) -> list[Any]:
        raise NotImplementedError(f"asac_gpu envs have no per-env methods ({method_name})")

    def env_is_wrapped(self, wrapper_class, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def _indices(self, indices: VecEnvIndices) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return indices
