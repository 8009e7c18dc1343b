"""MJX stepping for test_mjx_parity.py, run in worker processes (XLA compiles one program per
model, single-threaded; two processes use both cores). Imports only JAX and MuJoCo."""
import numpy as np

import _jaxcfg


def step_states(xml, frame_skip, fields):
    """From each state (a dict of time, qpos, qvel, act, qacc_warmstart, ctrl), one env step:
    frame_skip × mjx.step. Returns (qpos, qvel) arrays, one row per state."""
    jax = _jaxcfg.setup()
    import jax.numpy as jnp
    import mujoco
    from mujoco import mjx

    m = mujoco.MjModel.from_xml_path(xml)
    mx = mjx.put_model(m)
    # One compiled program per model: a single mjx.step (vmapping or scanning it doubles XLA's
    # compile time), called frame_skip times per state. make_data's dtypes are the ones
    # mjx.step returns, so the jitted step compiles once.
    tmpl = mjx.make_data(mx)
    step = jax.jit(lambda d: mjx.step(mx, d))
    qpos, qvel = [], []
    for f in fields:
        d = tmpl.replace(**{k: jnp.asarray(v) for k, v in f.items()})
        for _ in range(frame_skip):
            d = step(d)
        qpos.append(np.asarray(d.qpos))
        qvel.append(np.asarray(d.qvel))
    return np.stack(qpos), np.stack(qvel)
