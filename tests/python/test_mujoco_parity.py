"""The native pool against the `mujoco` Python package (3.17.0): the same model file and the same
state, stepped with the same float64 controls, give exactly the same physics state (qpos, qvel
compared with ==, every step), for all seven tasks. Two ways of copying the state:

* Gymnasium's way: `mj_resetData`, then qpos/qvel, then `mj_forward` (our `set_state` after a
  reset does the same);
* the full integration state of a mid-episode env (`mj_getState` / `mj_setState` with
  `mjSTATE_INTEGRATION`: time, qpos, qvel, act, warm start, controls, applied forces, ...).
"""
import mujoco
import numpy as np
import pytest

import asac_gpu
from conftest import TASKS

SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


def _step_both(venv, d, m, i, a_all, rng):
    """One env step of env i in both; returns False when the native env ended (auto-reset)."""
    d.ctrl[:] = a_all[i]
    mujoco.mj_step(m, d, nstep=venv.frame_skip)
    _, _, term, trunc, _ = venv.step(a_all)
    if term[i] or trunc[i]:
        return False
    qpos, qvel = venv.get_state(i)
    assert np.array_equal(qpos, d.qpos), f"qpos differs by {np.max(np.abs(qpos - d.qpos)):.3g}"
    assert np.array_equal(qvel, d.qvel), f"qvel differs by {np.max(np.abs(qvel - d.qvel)):.3g}"
    return True


@pytest.mark.parametrize("env_id", TASKS)
def test_same_state_same_physics(env_id):
    venv = asac_gpu.VectorEnv(env_id, 2, seed=21)
    venv.reset()
    m = mujoco.MjModel.from_xml_path(venv.xml_path)
    lo, hi = venv.single_action_space.low.astype(np.float64), venv.single_action_space.high.astype(np.float64)
    rng = np.random.default_rng(3)

    # 1. Gymnasium-style copy into a fresh MjData: reset, qpos/qvel, mj_forward (again after
    # every auto-reset of the native env, from its new episode's start state).
    def fresh_copy():
        qpos, qvel = venv.get_state(0)
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = qpos, qvel
        mujoco.mj_forward(m, d)
        return d

    d = fresh_copy()
    compared = 0
    for _ in range(200):
        a = rng.uniform(lo, hi, size=(2, lo.size))
        if _step_both(venv, d, m, 0, a, rng):
            compared += 1
        else:
            d = fresh_copy()
    assert compared >= 100, f"only {compared} steps compared"

    # 2. Mid-episode: the full integration state of env 1, whatever it went through so far.
    for _ in range(3):
        st = venv.get_integration_state(1)
        assert st.size == mujoco.mj_stateSize(m, SPEC)
        d2 = mujoco.MjData(m)
        mujoco.mj_setState(m, d2, st, SPEC)
        n = 0
        for _ in range(40):
            a = rng.uniform(lo, hi, size=(2, lo.size))
            if not _step_both(venv, d2, m, 1, a, rng):
                break
            n += 1
        compared += n
    assert compared >= 110
    venv.close()
