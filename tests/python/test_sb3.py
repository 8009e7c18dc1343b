"""Stable-Baselines3 SAC on asac_gpu.VectorEnv through tools/sb3_vec_env.py (opt-in).

SB3 pulls torch (several GB of wheels), so this check is off by default: install it with
`ASAC_SB3=1 tools/setup.sh` and run it with `ASAC_SB3=1 .deps/venv/bin/python -m pytest
tests/python -q` (or `ASAC_SB3=1 cargo test --test python_checks`). With ASAC_SB3=1 and SB3
missing, the test fails instead of skipping.
"""
import os

import numpy as np
import pytest

import asac_gpu

pytestmark = pytest.mark.skipif(os.environ.get("ASAC_SB3") != "1", reason="opt-in: set ASAC_SB3=1 (see the module docs)")


def test_sb3_sac_trains_on_vector_env():
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.vec_env import VecMonitor

    from sb3_vec_env import SB3VecEnv

    torch.set_num_threads(1)
    env = VecMonitor(SB3VecEnv(asac_gpu.VectorEnv("InvertedPendulum-v5", 4, seed=0)))
    model = SAC(
        "MlpPolicy",
        env,
        learning_starts=400,
        batch_size=64,
        policy_kwargs={"net_arch": [64, 64]},
        train_freq=1,
        gradient_steps=1,
        seed=0,
        device="cpu",
        verbose=0,
    )
    model.learn(total_timesteps=3000)
    assert model.num_timesteps >= 3000
    # SB3 saw finished episodes (terminal_observation / dones through the adapter)
    assert len(model.ep_info_buffer) > 0
    lengths = [e["l"] for e in model.ep_info_buffer]
    assert all(1 <= n <= asac_gpu.MAX_EPISODE_STEPS for n in lengths)
    obs = env.reset()
    act, _ = model.predict(obs, deterministic=True)
    assert act.shape == (4, 1) and np.all(np.abs(act) <= 3.0)
    env.close()
