#!/usr/bin/env python3
"""Gymnasium-v5 parity fixtures for tests/env_parity.rs (spec: ../shared/reference/gymnasium-mujoco.md §8).

Run with the reference venv that tools/setup.sh creates (gymnasium[mujoco]==1.4.0, mujoco==3.17.0):

    .deps/venv/bin/python tools/gen_reference.py [--out .deps/fixtures/gym_v5.bin.gz]

tools/setup.sh calls it when the fixture is missing or older than this file. The output is generated,
never committed (.deps/ is git-ignored). Deterministic: the same versions give the same bytes.

What is recorded, per task (the seven v5 ids), per episode (several seeds, >= 3 episodes and >= 1000
steps per task):
  `env = gym.make(id)`; `env.reset(seed=s)`; the episode's start state (qpos, qvel) is the reset state,
  or the reset state plus extra noise, or a hand-made state that reaches a given termination branch
  (§8.A.7); it is copied in with `env.unwrapped.set_state(qpos, qvel)` (mj_forward; warmstart still 0
  from the reset), and the start observation is `env.unwrapped._get_obs()`. Then float64 actions
  U[s·lo, s·hi) of the actuators' ctrlrange, s = 1 or 1.5 (MuJoCo clamps inside), from an independent
  numpy Generator, until terminated or truncated. For each step: the action, the full integration
  state before the step (mj_getState, mjSTATE_INTEGRATION), the pre-step reference position
  (Hopper/Walker2d/HalfCheetah: (qpos[0], 0); Ant: data.xpos[1][0:2]; Humanoid: gymnasium's own
  humanoid_v5.mass_center(model, data); the pendulums: (0, 0)), and what env.step returned: obs,
  reward (as float; InvertedPendulum's int becomes 0.0/1.0), the info reward terms, terminated,
  truncated.

FORMAT — one gzip stream (gzip.compress, mtime 0) of this little-endian byte layout:
  str  := u32 byte length, then that many UTF-8 bytes
  file := b"ASACGYM1"                    8-byte magic (format version 1)
          str gymnasium_version          e.g. "1.4.0"
          str mujoco_version             mujoco.__version__, e.g. "3.17.0"
          str numpy_version
          u32 n_tasks
          task × n_tasks
  task := str id                         e.g. "Hopper-v5"
          str xml                        asset file name, e.g. "hopper.xml"
          str xml_sha256                 hex sha256 of env.unwrapped.fullpath
          u32 nq, nv, nu, obs_dim, nstate, n_terms     (nstate = mj_stateSize(INTEGRATION))
          str term_name × n_terms        info keys, in gymnasium's info order: every "reward_*" key,
                                         plus IDP's "distance_penalty" and "velocity_penalty"
          u32 n_episodes
          episode × n_episodes
  episode := str label                   e.g. "reset", "noise", "clamp1.5", "crouch->height"
          u64 seed                       the reset seed
          f64 action_scale               1.0 or 1.5
          u32 n_steps
          f64 qpos[nq], f64 qvel[nv]     the start state given to set_state
          f64 obs0[obs_dim]              _get_obs() right after set_state
          step × n_steps
  step := f64 action[nu]
          f64 state_before[nstate]       mj_getState(..., mjSTATE_INTEGRATION) before the step
          f64 before[2]                  the pre-step reference position (see above)
          f64 obs[obs_dim]
          f64 reward
          f64 terms[n_terms]
          u8 terminated, u8 truncated
Every f64 is the raw IEEE-754 double (lossless).
"""
import argparse
import gzip
import hashlib
import os
import struct
import sys
import time

import numpy as np
import gymnasium as gym
import mujoco
from gymnasium.envs.mujoco.humanoid_v5 import mass_center

MAGIC = b"ASACGYM1"
STATE = mujoco.mjtState.mjSTATE_INTEGRATION
MIN_STEPS = 1000
MAX_EPISODES = 400


class Out:
    def __init__(self):
        self.parts = []

    def raw(self, b):
        self.parts.append(b)

    def u8(self, x):
        self.raw(struct.pack("<B", x))

    def u32(self, x):
        self.raw(struct.pack("<I", x))

    def u64(self, x):
        self.raw(struct.pack("<Q", x))

    def f64s(self, xs):
        a = np.asarray(xs, dtype=np.float64).ravel()
        self.raw(a.astype("<f8").tobytes())

    def s(self, text):
        b = text.encode()
        self.u32(len(b))
        self.raw(b)

    def bytes(self):
        return b"".join(self.parts)


# ---- termination branches (mirroring gymnasium's is_healthy / terminated logic), for coverage ----

def branch(id, d):
    q, v = d.qpos, d.qvel
    if id == "Hopper-v5":
        r = []
        if not np.all((-100 < np.r_[q[2:], v]) & (np.r_[q[2:], v] < 100)):
            r.append("state")
        if not 0.7 < q[1]:
            r.append("height")
        if not -0.2 < q[2] < 0.2:
            r.append("angle")
        return "+".join(r)
    if id == "Walker2d-v5":
        r = []
        if not 0.8 < q[1]:
            r.append("low")
        if not q[1] < 2.0:
            r.append("high")
        if not -1 < q[2] < 1:
            r.append("angle")
        return "+".join(r)
    if id == "Ant-v5":
        if not np.all(np.isfinite(np.r_[q, v])):
            return "nonfinite"
        return "low" if q[2] < 0.2 else "high"
    if id == "Humanoid-v5":
        return "low" if q[2] <= 1.0 else "high"
    if id == "InvertedDoublePendulum-v5":
        return "tip_low"
    if id == "InvertedPendulum-v5":
        return "angle"
    return "?"


# ---- start states ----

def feet_down(u):
    """Shift the root height so the lowest geom (bottom ≈ centre z − size[0]) touches the floor."""
    m, d = u.model, u.data
    u.set_state(d.qpos.copy(), d.qvel.copy())
    zmin = min(d.geom_xpos[g][2] - m.geom_size[g][0] for g in range(1, m.ngeom))
    q = d.qpos.copy()
    q[1] -= zmin
    return q


def crouch(angles):
    """Planar walkers: bend the leg joints (qpos[3:]) and put the feet on the floor."""

    def f(u, q, v, rng):
        for i, a in enumerate(angles):
            q[3 + i] = a
        u.set_state(q, v)
        return feet_down(u), v

    return f


def setv(**kw):
    """Set qpos / qvel entries: setv(q2=0.26, v2=-80.0)."""

    def f(u, q, v, rng):
        for k, x in kw.items():
            (q if k[0] == "q" else v)[int(k[1:])] = x
        return q, v

    return f


def noise(sq, sv):
    """Reset state + U(-sq, sq) on qpos + N(0, sv) on qvel."""

    def f(u, q, v, rng):
        return q + rng.uniform(-sq, sq, q.shape), v + sv * rng.standard_normal(v.shape)

    return f


# id: (noise kwargs for the "noise" episode, extra episodes [(label, start fn, action scale, wanted branch)])
PLANS = {
    "Hopper-v5": ((0.02, 0.2), [
        ("crouch->height", crouch([-0.3, -0.8, -0.5]), 1.0, "height"),
        ("fast_foot->state", setv(v5=300.0), 1.0, "state"),
    ]),
    "Walker2d-v5": ((0.02, 0.2), [
        ("jump->high", setv(v1=6.0), 1.0, "high"),
        ("crouch->low", crouch([-0.4, -0.9, 0.3, -0.4, -0.9, 0.3]), 1.0, "low"),
    ]),
    "HalfCheetah-v5": ((0.2, 0.3), []),
    "Ant-v5": ((0.05, 0.3), [
        ("jump->high", setv(v2=6.0), 1.0, "high"),
        ("slam->low", setv(q2=0.26, v2=-80.0), 1.0, "low"),
    ]),
    "Humanoid-v5": ((0.03, 0.1), [
        ("jump->high", setv(v2=5.0), 1.0, "high"),
    ]),
    "InvertedDoublePendulum-v5": ((0.05, 0.1), []),
    "InvertedPendulum-v5": ((0.01, 0.02), []),
}
# Episodes of these kinds must end in truncation (step 1000).
WANT_TRUNC = {"HalfCheetah-v5": "reset"}


def reward_terms(info):
    return [k for k in info if k.startswith("reward_") or k in ("distance_penalty", "velocity_penalty")]


def before_pos(id, m, d):
    if id in ("Hopper-v5", "Walker2d-v5", "HalfCheetah-v5"):
        return [d.qpos[0], 0.0]
    if id == "Ant-v5":
        return list(d.xpos[1][0:2])  # main_body = 1 (torso), stale xpos
    if id == "Humanoid-v5":
        return list(mass_center(m, d))  # gymnasium's own function (einsum over body_mass, xipos)
    return [0.0, 0.0]


def run_episode(env, id, seed, start, scale, act_seed, extra_seed):
    u = env.unwrapped
    m, d = u.model, u.data
    obs_reset, _ = env.reset(seed=seed)
    q, v = d.qpos.copy(), d.qvel.copy()
    if start is not None:
        q, v = start(u, q, v, np.random.default_rng(extra_seed))
        q, v = np.array(q, dtype=np.float64), np.array(v, dtype=np.float64)
    u.set_state(q, v)
    obs0 = u._get_obs().copy()
    if start is None:
        assert np.array_equal(obs0, obs_reset), f"{id}: set_state(reset state) changed the observation"
    lo, hi = m.actuator_ctrlrange.T.copy()
    rng = np.random.default_rng(act_seed)
    nstate = mujoco.mj_stateSize(m, STATE)
    steps = []
    terms = None
    while True:
        a = rng.uniform(scale * lo, scale * hi)  # float64
        st = np.empty(nstate)
        mujoco.mj_getState(m, d, st, STATE)
        bef = before_pos(id, m, d)
        obs, r, te, tr, info = env.step(a)
        names = reward_terms(info)
        if terms is None:
            terms = names
        assert names == terms, (id, names, terms)
        steps.append((a, st, bef, np.asarray(obs, dtype=np.float64).copy(), float(r),
                      [float(info[k]) for k in names], bool(te), bool(tr)))
        if te or tr:
            why = branch(id, d) if te else "truncated"
            if te and tr:
                why += "+truncated"
            return q, v, obs0, steps, terms, why


def gen_task(id, out, log):
    env = gym.make(id)
    u = env.unwrapped
    m = u.model
    xml = os.path.basename(u.fullpath)
    with open(u.fullpath, "rb") as f:
        sha = hashlib.sha256(f.read()).hexdigest()
    (nq, nv), nstate = (m.nq, m.nv), mujoco.mj_stateSize(m, STATE)
    (sq, sv), extra = PLANS[id]
    tidx = list(PLANS).index(id)
    # (label, seed, start, scale, wanted branch)
    plan = [("reset", 0, None, 1.0, WANT_TRUNC.get(id) == "reset" and "truncated"),
            ("noise", 1, noise(sq, sv), 1.0, None),
            ("clamp1.5", 2, None, 1.5, None)]
    for i, (label, start, scale, want) in enumerate(extra):
        plan.append((label, 3 + i, start, scale, want))
    episodes, terms, total = [], None, 0
    k = 0
    while k < len(plan) or total < MIN_STEPS:
        if k < len(plan):
            label, seed, start, scale, want = plan[k]
        else:  # fillers: plain reset states, alternating action scales
            seed = k
            scale = 1.5 if k % 2 else 1.0
            label, start, want = ("filler1.5" if k % 2 else "filler"), None, None
        # Episodes with a wanted branch try a few action seeds until they reach it.
        for attempt in range(64):
            act_seed = 1_000_003 * (tidx + 1) + 1009 * k + attempt
            q, v, obs0, steps, t, why = run_episode(env, id, seed, start, scale, act_seed, 7919 * (tidx + 1) + k)
            if not want or why == want:
                break
        else:
            raise SystemExit(f"{id}: episode '{label}' never reached branch '{want}' (last: {why})")
        if terms is None:
            terms = t
        assert t == terms
        episodes.append((label, seed, scale, q, v, obs0, steps, why))
        total += len(steps)
        k += 1
        if k > MAX_EPISODES:
            raise SystemExit(f"{id}: more than {MAX_EPISODES} episodes")
    env.close()

    out.s(id)
    out.s(xml)
    out.s(sha)
    for x in (nq, nv, m.nu, episodes[0][5].size, nstate, len(terms)):
        out.u32(x)
    for t in terms:
        out.s(t)
    out.u32(len(episodes))
    ends = {}
    for label, seed, scale, q, v, obs0, steps, why in episodes:
        out.s(label)
        out.u64(seed)
        out.f64s([scale])
        out.u32(len(steps))
        out.f64s(q)
        out.f64s(v)
        out.f64s(obs0)
        for a, st, bef, obs, r, tv, te, tr in steps:
            out.f64s(a)
            out.f64s(st)
            out.f64s(bef)
            out.f64s(obs)
            out.f64s([r])
            out.f64s(tv)
            out.u8(te)
            out.u8(tr)
        ends[why] = ends.get(why, 0) + 1
    named = ", ".join(f"{e[0]}:{len(e[6])}:{e[7]}" for e in episodes[: 3 + len(extra)])
    log(f"{id:26s} episodes {len(episodes):3d}  steps {total:5d}  ends {dict(sorted(ends.items()))}  [{named}]")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", ".deps", "fixtures", "gym_v5.bin.gz"))
    ap.add_argument("-q", "--quiet", action="store_true")
    args = ap.parse_args()
    t0 = time.time()
    log = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr))
    out = Out()
    out.raw(MAGIC)
    out.s(gym.__version__)
    out.s(mujoco.__version__)
    out.s(np.__version__)
    out.u32(len(PLANS))
    for id in PLANS:
        gen_task(id, out, log)
    raw = out.bytes()
    z = gzip.compress(raw, compresslevel=9, mtime=0)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    tmp = args.out + ".tmp"
    with open(tmp, "wb") as f:
        f.write(z)
    os.replace(tmp, args.out)
    log(f"wrote {args.out}: {len(z)} bytes ({len(raw)} raw), gymnasium {gym.__version__}, "
        f"mujoco {mujoco.__version__}, {time.time() - t0:.1f} s")


if __name__ == "__main__":
    main()
