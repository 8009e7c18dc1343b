"""One gradient step of our learner (CPU backend; wgpu too where an adapter exists) against a
small JAX float64 implementation of the Averaged-SAC losses of design §4.

The reference below is written from the design notes, not from the Rust code: MLPs with ReLU,
the tanh-Gaussian policy with the stable log-det term, the K averaged target estimates (the
current target plus the K−1 snapshots of the ring), the losses J_Q, J_V, J_π, J(α) and their
gradients by `jax.grad`, then Adam (PyTorch's), the Polyak update and the snapshot push.

Each case starts from a state that exercises everything: the crate's initial parameters with
the target and every snapshot perturbed away from the online network, non-zero Adam moments at
step 2999 (so bias corrections matter and step 3000 pushes a snapshot into a full ring), and a
replay of 384 random transitions (20 % terminal) from which the step samples its minibatch of
256. The bridge reports the minibatch rows and the noise the step drew (pure functions of
(seed, step)); the reference recomputes the step from exactly those.

Tolerance: 1e-5 relative (float32 against float64) for every loss and statistic and for every
gradient tensor (max |Δ| over the tensor ≤ 1e-5 · max |g_ref|); the new parameters and Adam
moments are checked against the reference update applied to our gradients. Measured worst
cases are printed (`-s`) and listed in the README.
"""
import math
import os

import numpy as np
import pytest

import asac_gpu
from conftest import jax_setup

jax = jax_setup()
import jax.numpy as jnp  # noqa: E402

OBS, ACT = 17, 6
ROWS = 384
STEP = 2999  # the step taken is number 3000: Adam's t = 3000, and 3000 % 1000 == 0 pushes a snapshot
REL = 1e-5
KINK = 1e-6  # pre-activations this close to 0 make ReLU's mask ambiguous between f32 and f64


def mlp(P, net, x, zs=None):
    n = sum(1 for k in P if k.startswith(net + ".") and k.endswith(".weight"))
    for l in range(n):
        x = x @ P[f"{net}.{l}.weight"].T + P[f"{net}.{l}.bias"]
        if l + 1 < n:
            if zs is not None:
                zs.append(x)
            x = jax.nn.relu(x)
    return x


def tanh_gaussian(head, eps):
    mu, raw = head[:, :ACT], head[:, ACT:]
    ls = jnp.clip(raw, -20.0, 2.0)
    u = mu + jnp.exp(ls) * eps
    logp = jnp.sum(-0.5 * eps**2 - ls - 0.5 * math.log(2 * math.pi) - 2 * (math.log(2) - u - jax.nn.softplus(-2 * u)), axis=1)
    return jnp.tanh(u), logp


def sub(P, net):
    """The parameters of one network (not its Adam moments)."""
    return {k: v for k, v in P.items() if k.startswith(net + ".") and k.count(".") == net.count(".") + 2}


def reference(P, cfg, n_snap, batch, eps, eps2):
    """Losses, statistics and gradients of one step at parameters P (float64), design §4."""
    s, a, r, s2, d = batch
    gamma, alpha = cfg["gamma"], P["alpha"][0]
    v2 = cfg["variant"] == "v2"
    if v2:
        a2, logp2 = tanh_gaussian(mlp(P, "pi", s2), eps2)
        sa2 = jnp.concatenate([s2, a2], axis=1)
        sets = [("q1_target", "q2_target")] + [(f"snapshot.{i}.0", f"snapshot.{i}.1") for i in range(n_snap)]
        qbar = sum(jnp.minimum(mlp(P, t1, sa2), mlp(P, t2, sa2))[:, 0] for t1, t2 in sets) / len(sets)
        y = r + gamma * (1 - d) * (qbar - alpha * logp2)
    else:
        sets = ["v_target"] + [f"snapshot.{i}.0" for i in range(n_snap)]
        vbar = sum(mlp(P, t, s2)[:, 0] for t in sets) / len(sets)
        y = r + gamma * (1 - d) * vbar
    y = jax.lax.stop_gradient(y)
    assert len(sets) == cfg["k"], "the ring is full in these cases: K sets are averaged"
    sa = jnp.concatenate([s, a], axis=1)

    def j_q(Pq, net):
        return 0.5 * jnp.mean((mlp(Pq, net, sa)[:, 0] - y) ** 2)

    def policy(Ppi):
        a_pi, logp = tanh_gaussian(mlp(Ppi, "pi", s), eps)
        spa = jnp.concatenate([s, a_pi], axis=1)
        return logp, mlp(P, "q1", spa)[:, 0], mlp(P, "q2", spa)[:, 0]

    def j_pi(Ppi):
        logp, q1p, q2p = policy(Ppi)
        return jnp.mean(alpha * logp - jnp.minimum(q1p, q2p))

    out, grads = {}, {}
    for net in ("q1", "q2"):
        out[f"j_{net}"], g = jax.value_and_grad(j_q)(sub(P, net), net)
        grads.update(g)
    logp, q1p, q2p = policy(sub(P, "pi"))
    out["pi_loss"], g = jax.value_and_grad(j_pi)(sub(P, "pi"))
    grads.update(g)
    if not v2:
        vt = jax.lax.stop_gradient(jnp.minimum(q1p, q2p) - alpha * logp)
        j_v = lambda Pv: 0.5 * jnp.mean((mlp(Pv, "v", s)[:, 0] - vt) ** 2)  # noqa: E731
        out["v_loss"], g = jax.value_and_grad(j_v)(sub(P, "v"))
        grads.update(g)
    if cfg["alpha_mode"] == "auto":
        h = -float(ACT) if cfg["target_entropy"] is None else cfg["target_entropy"]
        lp = jax.lax.stop_gradient(logp)
        # J(α) = mean(−α(log π + H̄)), differentiated w.r.t. log α at α = the state's α
        j_a = lambda la: jnp.mean(-jnp.exp(la) * (lp + h))  # noqa: E731
        la = jnp.log(alpha)
        out["alpha_loss"], grads["log_alpha"] = jax.value_and_grad(j_a)(la)
        grads["log_alpha"] = jnp.reshape(grads["log_alpha"], (1,))
    out["q_loss"] = out.pop("j_q1") + out.pop("j_q2")
    out["q_mean"] = jnp.mean(mlp(P, "q1", sa)[:, 0])
    out["target_mean"] = jnp.mean(y)
    out["logp_mean"] = jnp.mean(logp)
    return {k: float(v) for k, v in out.items()}, {k: np.asarray(v) for k, v in grads.items()}


def kink_distance(P, cfg, batch, eps):
    """The smallest |pre-activation| of a hidden unit over every pass that is differentiated
    (Q₁, Q₂ at (s, a) and at (s, ã), π at s, V at s). Closer to 0 than float32's rounding of
    the pre-activation (~1e-7 here), ReLU's mask may differ between float32 and float64, and a
    single flipped unit changes a gradient by far more than 1e-5 of its scale: such a case
    compares nothing meaningful, so the cases below avoid it."""
    s, a = batch[0], batch[1]
    zs = []
    sa = jnp.concatenate([s, a], axis=1)
    a_pi, _ = tanh_gaussian(mlp(P, "pi", s, zs), eps)
    spa = jnp.concatenate([s, a_pi], axis=1)
    for net in ("q1", "q2"):
        mlp(P, net, sa, zs)
        mlp(P, net, spa, zs)
    if cfg["variant"] == "v1":
        mlp(P, "v", s, zs)
    return min(float(jnp.min(jnp.abs(z))) for z in zs)


def start_state(learner, cfg, rng):
    """The crate's initial parameters, with targets/snapshots perturbed, Adam moments and step
    set so that this step is Adam step 3000 and pushes a snapshot into the full ring."""
    t, sc = learner.state_dict()
    t = {k: v.copy() for k, v in t.items()}
    nets = ["pi", "q1", "q2"] + (["v"] if cfg["variant"] == "v1" else [])
    for k in list(t):
        base = k.split(".")[0]
        if base in nets and k.endswith(".exp_avg"):
            t[k] = (rng.normal(0, 1e-3, t[k].shape)).astype(np.float32)
        elif base in nets and k.endswith(".exp_avg_sq"):
            t[k] = (np.abs(rng.normal(0, 1e-5, t[k].shape))).astype(np.float32)
    members = ["v"] if cfg["variant"] == "v1" else ["q1", "q2"]
    targets = ["v_target"] if cfg["variant"] == "v1" else ["q1_target", "q2_target"]
    online = {}
    for tgt, mem in zip(targets, members):
        for k in [k for k in t if k.startswith(mem + ".") and k.count(".") == 2]:
            rest = k[len(mem):]
            t[tgt + rest] = (t[k] + rng.normal(0, 0.01, t[k].shape)).astype(np.float32)
            online[(mem, rest)] = t[k]
    n_snap = cfg["k"] - 1
    for i in range(n_snap):
        for m, mem in enumerate(members):
            for (mm, rest), w in online.items():
                if mm == mem:
                    t[f"snapshot.{i}.{m}{rest}"] = (w + rng.normal(0, 0.05, w.shape)).astype(np.float32)
    if cfg["alpha_mode"] == "auto":
        la = np.float32(math.log(0.15))
        t["log_alpha"] = np.array([la], np.float32)
        t["alpha"] = np.exp(np.array([la], np.float32)).astype(np.float32)
        t["log_alpha.exp_avg"] = np.array([2e-3], np.float32)
        t["log_alpha.exp_avg_sq"] = np.array([3e-5], np.float32)
    sc = dict(sc, step=STEP, snapshot_len=n_snap, snapshot_head=(3 % n_snap) if n_snap else 0)
    return t, sc


def replay(rng):
    return {
        "obs": rng.normal(0, 1, (ROWS, OBS)).astype(np.float32),
        "act": rng.uniform(-1, 1, (ROWS, ACT)).astype(np.float32),
        "rew": rng.normal(0, 1, ROWS).astype(np.float32),
        "next_obs": rng.normal(0, 1, (ROWS, OBS)).astype(np.float32),
        "terminated": rng.uniform(0, 1, ROWS) < 0.2,
    }


def close(got, want, tol, what):
    err = np.abs(np.asarray(got, np.float64) - want)
    bad = err > tol
    assert not bad.any(), f"{what}: {bad.sum()} entries off, worst {err.max():.3g} (tolerance there {np.ravel(tol)[np.argmax(err)]:.3g})"


def adam_ref(p, g, m, v, cfg, t):
    b1, b2 = cfg["adam_beta1"], cfg["adam_beta2"]
    m = b1 * m + (1 - b1) * g
    v = b2 * v + (1 - b2) * g * g
    step_size = cfg["lr"] / (1 - b1**t)
    bc2 = math.sqrt(1 - b2**t)
    return p - step_size * (m / (np.sqrt(v) / bc2 + cfg["adam_eps"])), m, v


CASES = {
    "sac-v1 K=1": dict(variant="v1", k=1),
    "sac-v1 K=5": dict(variant="v1", k=5),
    "sac-v1 K=10": dict(variant="v1", k=10),
    "sac-v1 K=10 online snapshots, learned alpha": dict(variant="v1", k=10, snapshot_source="online", alpha_mode="auto"),
    "sac-v2 K=1": dict(variant="v2", k=1, alpha_mode="auto"),
    "sac-v2 K=5": dict(variant="v2", k=5, alpha_mode="auto"),
    "sac-v2 K=10": dict(variant="v2", k=10, alpha_mode="auto"),
}
SEED = 7


def run_case(name, backend):
    """Build the case, run our step, compute the reference. The replay data is the first of a
    fixed sequence of data seeds whose minibatch keeps every differentiated pre-activation at
    least KINK from ReLU's kink (see kink_distance): the minibatch rows and the noise of the
    step are pure functions of (seed, step), so they are known before the step runs."""
    cfg = dict(CASES[name])
    learner = asac_gpu.Learner(cfg, OBS, ACT, seed=SEED, backend=backend)
    cfg = learner.config
    n, f64 = cfg["batch_size"], lambda x: jnp.asarray(np.asarray(x, np.float64))  # noqa: E731
    idx = asac_gpu.minibatch_indices(SEED, STEP, n, ROWS)
    eps = asac_gpu.update_noise(SEED, STEP, 0, n * ACT).reshape(n, ACT)
    eps2 = asac_gpu.update_noise(SEED, STEP, n * ACT, n * ACT).reshape(n, ACT)
    for attempt in range(50):
        rng = np.random.default_rng([list(CASES).index(name), attempt])
        t0, sc0 = start_state(learner, cfg, rng)
        data = replay(rng)
        batch = tuple(f64(data[k][idx]) for k in ("obs", "act", "rew", "next_obs", "terminated"))
        P = {k: f64(v) for k, v in t0.items()}
        if kink_distance(P, cfg, batch, f64(eps)) > KINK:
            break
    else:
        raise AssertionError(f"{name}: no data seed keeps the pre-activations {KINK} away from ReLU's kink")
    learner.load_state_dict(t0, sc0)
    out = learner.gradient_step(data)
    assert out["step"] == STEP and learner.steps == STEP + 1
    np.testing.assert_array_equal(out["indices"], idx)
    np.testing.assert_array_equal(out["eps"], eps)
    if cfg["variant"] == "v2":
        np.testing.assert_array_equal(out["eps2"], eps2)
    else:
        assert out["eps2"] is None
    losses, grads = reference(P, cfg, sc0["snapshot_len"], batch, f64(eps), f64(eps2))
    return learner, cfg, t0, sc0, out, losses, grads


def check_step(name, backend):
    learner, cfg, t0, sc0, out, losses, ref_grads = run_case(name, backend)
    m = out["metrics"]
    worst = {}
    ours = {"q_loss": m["q_loss"], "pi_loss": m["pi_loss"], "q_mean": m["q_mean"], "target_mean": m["target_mean"], "logp_mean": m["logp_mean"]}
    if cfg["variant"] == "v1":
        ours["v_loss"] = m["v_loss"]
    if cfg["alpha_mode"] == "auto":
        ours["alpha_loss"] = m["alpha_loss"]
    assert set(ours) == set(losses), (sorted(ours), sorted(losses))
    for k, ref in losses.items():
        rel = abs(ours[k] - ref) / max(abs(ref), 1e-6)
        worst[k] = rel
        assert rel <= REL, f"{name} [{backend}]: {k} = {ours[k]!r}, reference {ref!r} (relative {rel:.2g})"
    # Gradients: every tensor, relative to its largest reference entry.
    g = out["grads"]
    want = {k + ".grad" if k != "log_alpha" else "log_alpha.grad": v for k, v in ref_grads.items()}
    assert set(g) == set(want), (sorted(set(g) ^ set(want)))
    gworst = 0.0
    for k, ref in want.items():
        assert g[k].shape == ref.shape, k
        scale = float(np.max(np.abs(ref)))
        rel = float(np.max(np.abs(g[k] - ref))) / max(scale, 1e-12)
        gworst = max(gworst, rel)
        assert rel <= REL, f"{name} [{backend}]: gradient {k} differs by {rel:.2g} of its scale {scale:.3g}"
    worst["gradients"] = gworst

    # The update: Adam (t = STEP + 1) on our gradients, Polyak, the snapshot push.
    t1, sc1 = learner.state_dict()
    t = STEP + 1
    nets = ["pi", "q1", "q2"] + (["v"] if cfg["variant"] == "v1" else [])
    new_online = {}
    for k in t0:
        base = k.split(".")[0]
        if base in nets and k.count(".") == 2:
            p, mm, vv = (np.asarray(t0[x], np.float64) for x in (k, k + ".exp_avg", k + ".exp_avg_sq"))
            gp = np.asarray(g[k + ".grad"], np.float64)
            p1, m1, v1 = adam_ref(p, gp, mm, vv, cfg, t)
            # float32 rounding, relative to the magnitudes of the summed terms (m may cancel)
            b1, b2 = cfg["adam_beta1"], cfg["adam_beta2"]
            close(t1[k + ".exp_avg"], m1, 1e-6 * (np.abs(b1 * mm) + np.abs((1 - b1) * gp)), k + ".exp_avg")
            close(t1[k + ".exp_avg_sq"], v1, 1e-6 * v1, k + ".exp_avg_sq")
            close(t1[k], p1, 1e-6 * (np.abs(p) + np.abs(p1 - p)) + 1e-12, k)
            new_online[k] = t1[k]
    if cfg["alpha_mode"] == "auto":
        la1, ma, va = adam_ref(float(t0["log_alpha"][0]), float(g["log_alpha.grad"][0]), float(t0["log_alpha.exp_avg"][0]), float(t0["log_alpha.exp_avg_sq"][0]), cfg, t)
        np.testing.assert_allclose(t1["log_alpha"][0], la1, rtol=1e-6)
        np.testing.assert_allclose(t1["alpha"][0], math.exp(la1), rtol=2e-6)
    else:
        assert t1["alpha"][0] == t0["alpha"][0] and t1["log_alpha"][0] == t0["log_alpha"][0]
    tau = cfg["tau"]
    members = ["v"] if cfg["variant"] == "v1" else ["q1", "q2"]
    targets = ["v_target"] if cfg["variant"] == "v1" else ["q1_target", "q2_target"]
    for tgt, mem in zip(targets, members):
        for k in [k for k in t0 if k.startswith(tgt + ".")]:
            rest = k[len(tgt):]
            want_t = tau * np.asarray(t1[mem + rest], np.float64) + (1 - tau) * np.asarray(t0[k], np.float64)
            np.testing.assert_allclose(t1[k], want_t, rtol=1e-6, atol=1e-8, err_msg=k)
    # Snapshot push into the full ring: slot `head` (the oldest) takes the source, the cursor moves.
    cap = cfg["k"] - 1
    if cap:
        head = sc0["snapshot_head"]
        assert (sc1["snapshot_head"], sc1["snapshot_len"]) == ((head + 1) % cap, cap)
        src = targets if cfg["snapshot_source"] == "target" else members
        for m_i, s_net in enumerate(src):
            for k in [k for k in t1 if k.startswith(s_net + ".") and k.count(".") == 2]:
                rest = k[len(s_net):]
                np.testing.assert_array_equal(t1[f"snapshot.{head}.{m_i}{rest}"], t1[k])
        for i in range(cap):
            if i != head:
                for k in [k for k in t0 if k.startswith(f"snapshot.{i}.")]:
                    np.testing.assert_array_equal(t1[k], t0[k])
    else:
        assert (sc1["snapshot_head"], sc1["snapshot_len"]) == (0, 0)
    print(f"{name} [{learner.backend}]: worst relative differences " + ", ".join(f"{k} {v:.2g}" for k, v in worst.items()))
    return worst


@pytest.mark.parametrize("name", list(CASES))
def test_cpu_step_matches_jax(name):
    check_step(name, "cpu")


def _wgpu_available():
    try:
        asac_gpu.Learner({"batch_size": 4, "hidden": [8]}, 3, 1, backend="wgpu")
        return True
    except RuntimeError:
        return False


@pytest.mark.skipif(os.environ.get("ASAC_SKIP_WGPU") == "1", reason="ASAC_SKIP_WGPU=1")
@pytest.mark.parametrize("name", ["sac-v1 K=10", "sac-v2 K=10"])
def test_wgpu_step_matches_jax(name):
    if not _wgpu_available():
        pytest.skip("no wgpu adapter (tools/setup.sh installs lavapipe as root)")
    check_step(name, "wgpu")


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="unknown field"):
        asac_gpu.Learner({"kk": 1}, OBS, ACT)
    with pytest.raises(ValueError, match="k must be at least 1"):
        asac_gpu.Learner({"k": 0}, OBS, ACT)
    with pytest.raises(ValueError, match="backend"):
        asac_gpu.Learner({}, OBS, ACT, backend="tpu")
    lrn = asac_gpu.Learner({"batch_size": 8, "hidden": [16]}, 3, 2)
    good = {"obs": np.zeros((5, 3)), "act": np.zeros((5, 2)), "rew": np.zeros(5), "next_obs": np.zeros((5, 3)), "terminated": np.zeros(5, bool)}
    with pytest.raises(ValueError, match=r"act must have shape \(5, 2\)"):
        lrn.gradient_step(dict(good, act=np.zeros((5, 3))))
    with pytest.raises(ValueError, match="not finite"):
        lrn.gradient_step(dict(good, rew=np.full(5, np.nan)))
    with pytest.raises(ValueError, match="lacks"):
        lrn.gradient_step({"obs": good["obs"]})
    t, sc = lrn.state_dict()
    with pytest.raises(ValueError, match="shape"):
        lrn.load_state_dict(dict(t, **{"pi.0.weight": np.zeros((2, 2), np.float32)}), sc)
    with pytest.raises(ValueError, match="missing tensor"):
        lrn.load_state_dict({k: v for k, v in t.items() if k != "q1.0.bias"}, sc)
    lrn.load_state_dict(t, sc)  # still usable after the failures
    out = lrn.gradient_step(good)
    assert out["step"] == 0 and lrn.steps == 1
