"""asac_gpu.VectorEnv against gymnasium.make(id) (Gymnasium 1.4.0, MuJoCo 3.17.0), all seven tasks.

Each VectorEnv env i is shadowed by its own `gymnasium.make(id)`: at every episode start (after
`reset()` and after each same-step auto-reset) the Gymnasium env is reset and given the native
env's state with `env.unwrapped.set_state(qpos, qvel)`; then both are stepped in open loop with
the same float64 actions (uniform in the bounds, and in 1.5x the bounds for a third of the
steps: actions are not clipped by either, MuJoCo clamps them). Every step compares observation,
final observation, reward, termination and truncation; the episodes cover terminations and, on
HalfCheetah (which never terminates), the 1000-step truncation. Tolerance 1e-9; the measured
difference is 0 on every task (the same libmujoco, the same float64 arithmetic).
"""
import numpy as np
import pytest

import gymnasium

import asac_gpu
from conftest import TASKS

TOL = 1e-9
N = 2


def _sync(venv, gym_env, i, obs_i, seed):
    gym_env.reset(seed=seed)
    qpos, qvel = venv.get_state(i)
    gym_env.unwrapped.set_state(qpos, qvel)
    g_obs = gym_env.unwrapped._get_obs()
    assert np.array_equal(g_obs, obs_i), f"env {i}: start observation differs after set_state"


@pytest.mark.parametrize("env_id", TASKS)
def test_vector_env_matches_gymnasium_make(env_id):
    steps = 1150 if env_id == "HalfCheetah-v5" else 600
    venv = asac_gpu.VectorEnv(env_id, N, seed=11)
    obs, _ = venv.reset()
    gyms = [gymnasium.make(env_id) for _ in range(N)]
    for i, g in enumerate(gyms):
        _sync(venv, g, i, obs[i], seed=i)
    lo, hi = venv.single_action_space.low.astype(np.float64), venv.single_action_space.high.astype(np.float64)
    rng = np.random.default_rng(7)
    worst = {"obs": 0.0, "reward": 0.0}
    ends = {"terminated": 0, "truncated": 0}
    for t in range(steps):
        scale = 1.5 if (t // 50) % 3 == 2 else 1.0
        a = rng.uniform(scale * lo, scale * hi, size=(N, lo.size))  # float64
        obs, rew, term, trunc, infos = venv.step(a)
        assert obs.dtype == np.float64 and rew.dtype == np.float64
        for i, g in enumerate(gyms):
            g_obs, g_rew, g_term, g_trunc, _ = g.step(a[i])
            ended = bool(term[i] or trunc[i])
            if ended:
                assert infos["_final_obs"][i]
                ours = infos["final_obs"][i]
            else:
                assert "_final_obs" not in infos or not infos["_final_obs"][i]
                ours = obs[i]
            d_obs = float(np.max(np.abs(g_obs - ours)))
            d_rew = abs(float(g_rew) - float(rew[i]))
            worst["obs"] = max(worst["obs"], d_obs)
            worst["reward"] = max(worst["reward"], d_rew)
            assert d_obs <= TOL, f"{env_id} step {t} env {i}: observation differs by {d_obs:.3g}"
            assert d_rew <= TOL, f"{env_id} step {t} env {i}: reward differs by {d_rew:.3g}"
            assert (bool(g_term), bool(g_trunc)) == (bool(term[i]), bool(trunc[i])), f"{env_id} step {t} env {i}: flags"
            if ended:
                ends["terminated"] += int(term[i])
                ends["truncated"] += int(trunc[i])
                _sync(venv, g, i, obs[i], seed=1000 + t)
    assert ends["terminated"] + ends["truncated"] > 0, "no episode ended: the auto-reset path was not exercised"
    if env_id == "HalfCheetah-v5":
        assert ends["truncated"] == N, ends
    print(f"{env_id}: max |Δobs| = {worst['obs']:.3g}, max |Δreward| = {worst['reward']:.3g}, ends {ends}")
    for g in gyms:
        g.close()
    venv.close()
