#!/usr/bin/env python3
"""Env steps/s from Python: asac_gpu.VectorEnv against Gymnasium's SyncVectorEnv and
AsyncVectorEnv and against mujoco.rollout, same task, same number of envs, same machine, one
process, printed side by side.

    .deps/venv/bin/python tools/bench_python_env.py --env Hopper-v5 --num-envs 16

What each line measures (random uniform float64 actions in the bounds, pre-generated):
* asac_gpu.VectorEnv, threads=T  -- `step()` of the native pool: N envs, obs/reward/termination,
  same-step auto-reset, NumPy arrays out (T worker threads; the GIL is released while stepping);
* gymnasium SyncVectorEnv / AsyncVectorEnv -- N `gymnasium.make(id)` envs (TimeLimit, the passive
  checker, OrderEnforcing), SAME_STEP autoreset like ours; Async runs one process per env;
* mujoco.rollout, nthread=T -- MuJoCo's own C++ thread pool stepping N open-loop trajectories
  (frame_skip mj_steps per env step, controls held): physics only, no observations, rewards or
  resets, so an upper bound for anything that steps these models from Python.
The first `--warmup` steps are not timed; each figure is the best of `--repeats` runs.
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np


def best_rate(fn, repeats):
    best = 0.0
    for _ in range(repeats):
        n, dt = fn()
        best = max(best, n / dt)
    return best


def bench_asac(env_id, n, steps, warmup, threads, repeats):
    import asac_gpu

    env = asac_gpu.VectorEnv(env_id, n, seed=0, threads=threads)
    env.reset()
    lo, hi = env.single_action_space.low.astype(np.float64), env.single_action_space.high.astype(np.float64)
    acts = np.random.default_rng(0).uniform(lo, hi, (100, n, lo.size))
    for t in range(warmup):
        env.step(acts[t % 100])

    def run():
        t0 = time.perf_counter()
        for t in range(steps):
            env.step(acts[t % 100])
        return n * steps, time.perf_counter() - t0

    r = best_rate(run, repeats)
    used = env.threads
    env.close()
    return r, used


def bench_gym(env_id, n, steps, warmup, kind, repeats):
    import gymnasium as gym
    from gymnasium.vector import AutoresetMode

    cls = gym.vector.SyncVectorEnv if kind == "sync" else gym.vector.AsyncVectorEnv
    envs = cls([lambda: gym.make(env_id) for _ in range(n)], autoreset_mode=AutoresetMode.SAME_STEP)
    envs.reset(seed=0)
    lo, hi = envs.single_action_space.low.astype(np.float64), envs.single_action_space.high.astype(np.float64)
    acts = np.random.default_rng(0).uniform(lo, hi, (100, n, lo.size))
    for t in range(warmup):
        envs.step(acts[t % 100])

    def run():
        t0 = time.perf_counter()
        for t in range(steps):
            envs.step(acts[t % 100])
        return n * steps, time.perf_counter() - t0

    r = best_rate(run, repeats)
    envs.close()
    return r


def bench_rollout(xml, frame_skip, n, steps, nthread, repeats):
    import mujoco
    from mujoco import rollout

    m = mujoco.MjModel.from_xml_path(xml)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    d0 = mujoco.MjData(m)
    x0 = np.zeros(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d0, x0, spec)
    init = np.tile(x0, (n, 1))
    lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
    ctrl = np.repeat(np.random.default_rng(0).uniform(lo, hi, (n, steps, m.nu)), frame_skip, axis=1)
    datas = [mujoco.MjData(m) for _ in range(max(1, nthread))]
    with rollout.Rollout(nthread=nthread) as r:
        state = np.empty((n, steps * frame_skip, x0.size))
        sens = np.empty((n, steps * frame_skip, m.nsensordata))
        r.rollout(m, datas, init, ctrl, state=state, sensordata=sens)  # warm-up

        def run():
            t0 = time.perf_counter()
            r.rollout(m, datas, init, ctrl, state=state, sensordata=sens)
            return n * steps, time.perf_counter() - t0

        return best_rate(run, repeats)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", default="Hopper-v5")
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--steps", type=int, default=500, help="timed vector steps per run")
    ap.add_argument("--warmup", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, nargs="*", default=None, help="thread counts (default: 1 and all cores)")
    ap.add_argument("--no-async", action="store_true", help="skip AsyncVectorEnv (one process per env)")
    a = ap.parse_args()

    import asac_gpu
    import gymnasium
    import mujoco

    cores = os.cpu_count() or 1
    threads = a.threads or sorted({1, cores})
    probe = asac_gpu.VectorEnv(a.env, 1)
    xml, fs = probe.xml_path, probe.frame_skip
    probe.close()
    print(
        f"{a.env}, {a.num_envs} envs, {a.steps} vector steps x best of {a.repeats}; {cores} cores; "
        f"gymnasium {gymnasium.__version__}, mujoco {mujoco.__version__}, numpy {np.__version__}"
    )
    rows = []
    for t in threads:
        r, used = bench_asac(a.env, a.num_envs, a.steps, a.warmup, t, a.repeats)
        rows.append((f"asac_gpu.VectorEnv threads={used}", r))
    base = rows[-1][1]
    rows.append(("gymnasium SyncVectorEnv (SAME_STEP)", bench_gym(a.env, a.num_envs, a.steps, a.warmup, "sync", a.repeats)))
    if not a.no_async:
        rows.append((f"gymnasium AsyncVectorEnv (SAME_STEP, {a.num_envs} processes)", bench_gym(a.env, a.num_envs, a.steps, a.warmup, "async", a.repeats)))
    for t in threads:
        rows.append((f"mujoco.rollout nthread={t} (physics only)", bench_rollout(xml, fs, a.num_envs, a.steps, t, a.repeats)))
    w = max(len(r[0]) for r in rows)
    ref = "vs VectorEnv(" + rows[len(threads) - 1][0].split()[-1] + ")"
    print(f"{'':{w}}  {'env-steps/s':>12}  {ref:>22}")
    for name, r in rows:
        print(f"{name:{w}}  {r:12.0f}  {r / base:21.2f}x")


if __name__ == "__main__":
    main()
