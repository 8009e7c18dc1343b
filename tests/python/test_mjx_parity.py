"""The native pool against MJX (`mujoco.mjx`, mujoco-mjx 3.17.0 on CPU JAX, float64): the same
model (the Gymnasium asset file), the same states (the full integration state of native envs in
the middle of random-action episodes: time, qpos, qvel, act, warm start), the same float64
controls; one env step (frame_skip × `mjx.step`, vmapped over the states) against our pool's step.

MJX is a different implementation (its own collision routines and constraint solver), so it
agrees only within a tolerance, measured here per task (2026-12, 32 states per task, after 30
random-action steps; max over states of max |Δ| over the coordinates):

| task                       | max abs Δqpos | max abs Δqvel | states within 1e-10 (qvel) |
|----------------------------|---------------|---------------|----------------------------|
| Hopper-v5                  | 1.4e-17       | 1.8e-15       | all                        |
| Walker2d-v5                | 9.4e-16       | 1.4e-13       | all                        |
| HalfCheetah-v5             | 4.8e-15       | 6.2e-14       | all                        |
| Ant-v5                     | 1.3e-2        | 0.77          | 26 of 31 (see below)       |
| InvertedDoublePendulum-v5  | 1.7e-16       | 4.7e-15       | all                        |
| InvertedPendulum-v5        | 5.6e-17       | 6.7e-16       | all                        |
| Humanoid-v5                | —             | —             | MJX 3.17.0 has no PGS solver (Humanoid's `solver="PGS"`): `put_model` raises NotImplementedError |

Ant: every state whose contact set does not change during the step agrees to ~1e-14; the states
where a foot touches down or lifts off within the 5 physics steps differ by up to ~1e-1 in qpos
and ~1 in qvel (MJX's capsule-plane contacts and its solver differ from MuJoCo's C code there).
The asserted tolerances are the measured figures with headroom (TOL below); a regression of
either side (the pool's physics, or a mujoco/mjx upgrade) beyond them fails.
"""
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

import mujoco

import asac_gpu

import _mjx_worker

SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
N_STATES = 32
WARMUP = 30
WORKERS = int(os.environ.get("ASAC_MJX_WORKERS", "2"))

# task: (qpos tol, qvel tol, minimum fraction of states within 1e-10 in qvel)
TOL = {
    "Hopper-v5": (1e-12, 1e-11, 1.0),
    "Walker2d-v5": (1e-12, 1e-10, 1.0),
    "HalfCheetah-v5": (1e-12, 1e-10, 1.0),
    "Ant-v5": (0.5, 5.0, 0.6),
    "InvertedDoublePendulum-v5": (1e-12, 1e-11, 1.0),
    "InvertedPendulum-v5": (1e-12, 1e-11, 1.0),
}


def _state_fields(m, states, ctrl):
    """Per state, the fields of its integration state. For these models that is time, qpos,
    qvel, act, qacc_warmstart and ctrl, with zero applied forces (checked)."""
    d = mujoco.MjData(m)
    out = []
    for st, c in zip(states, ctrl):
        mujoco.mj_resetData(m, d)
        mujoco.mj_setState(m, d, st, SPEC)
        assert not d.qfrc_applied.any() and not d.xfrc_applied.any() and m.nmocap == 0 and m.neq == 0
        d.ctrl[:] = c
        out.append({k: np.array(getattr(d, k), dtype=np.float64) for k in ("time", "qpos", "qvel", "act", "qacc_warmstart", "ctrl")})
    return out


def _native_case(env_id):
    """States of native envs mid-episode, the actions, and the pool's next (qpos, qvel)."""
    venv = asac_gpu.VectorEnv(env_id, N_STATES, seed=5)
    venv.reset()
    lo, hi = venv.single_action_space.low.astype(np.float64), venv.single_action_space.high.astype(np.float64)
    rng = np.random.default_rng(0)
    for _ in range(WARMUP):
        venv.step(rng.uniform(lo, hi, (N_STATES, lo.size)))
    states = [venv.get_integration_state(i) for i in range(N_STATES)]
    a = rng.uniform(lo, hi, (N_STATES, lo.size))
    _, _, term, trunc, _ = venv.step(a)
    keep = ~(term | trunc)  # envs that auto-reset in this step have no "next state" to compare
    ours = [venv.get_state(i) for i in range(N_STATES)]
    m = mujoco.MjModel.from_xml_path(venv.xml_path)
    case = (venv.xml_path, venv.frame_skip, _state_fields(m, states, a)), ours, keep
    venv.close()
    return case


@pytest.fixture(scope="module")
def mjx_results():
    """Every task's MJX step, computed in WORKERS processes at once (XLA's compile of mjx.step,
    one per model, is single-threaded and dominates this module's time)."""
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=WORKERS, mp_context=ctx) as pool:
        jobs = {}
        # the slowest compiles first
        for env_id in ["Hopper-v5", "Ant-v5", "Walker2d-v5", "InvertedDoublePendulum-v5", "InvertedPendulum-v5", "HalfCheetah-v5"]:
            args, ours, keep = _native_case(env_id)
            jobs[env_id] = (pool.submit(_mjx_worker.step_states, *args), ours, keep)
        yield {k: (f.result(timeout=1200), ours, keep) for k, (f, ours, keep) in jobs.items()}


@pytest.mark.parametrize("env_id", list(TOL))
def test_pool_matches_mjx(mjx_results, env_id):
    (qpos, qvel), ours, keep = mjx_results[env_id]
    dq = np.array([np.max(np.abs(qpos[i] - ours[i][0])) for i in range(N_STATES)])[keep]
    dv = np.array([np.max(np.abs(qvel[i] - ours[i][1])) for i in range(N_STATES)])[keep]
    tq, tv, frac = TOL[env_id]
    within = float(np.mean(dv <= 1e-10))
    print(
        f"{env_id}: {keep.sum()} states, max|Δqpos| {dq.max():.3g} (median {np.median(dq):.3g}), "
        f"max|Δqvel| {dv.max():.3g} (median {np.median(dv):.3g}), within 1e-10: {within:.2f}"
    )
    assert keep.sum() >= N_STATES // 2
    assert dq.max() <= tq, f"{env_id}: qpos differs from MJX by {dq.max():.3g} > {tq:g}"
    assert dv.max() <= tv, f"{env_id}: qvel differs from MJX by {dv.max():.3g} > {tv:g}"
    assert within >= frac, f"{env_id}: only {within:.2f} of the states agree with MJX within 1e-10 (want ≥ {frac})"


def test_humanoid_is_unsupported_by_mjx():
    """Humanoid-v5 uses the PGS solver, which MJX 3.17.0 does not implement. If a later MJX adds
    it, this test fails: then measure Humanoid's tolerance and add it to TOL."""
    import _jaxcfg

    _jaxcfg.setup()
    from mujoco import mjx

    venv = asac_gpu.VectorEnv("Humanoid-v5", 1)
    m = mujoco.MjModel.from_xml_path(venv.xml_path)
    assert m.opt.solver == mujoco.mjtSolver.mjSOL_PGS
    with pytest.raises(NotImplementedError, match="PGS"):
        mjx.put_model(m)
