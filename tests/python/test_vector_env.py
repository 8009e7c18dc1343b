"""asac_gpu.VectorEnv as a Gymnasium 1.4.0 VectorEnv: spaces, same-step autoreset infos,
seeding, thread-count independence, the applicable parts of Gymnasium's env checker,
Gymnasium's vector wrappers, and bad input raising Python exceptions (never crashing)."""
import gc

import numpy as np
import pytest

import gymnasium
from gymnasium.utils import env_checker as ec
from gymnasium.vector import AutoresetMode

import asac_gpu
from conftest import TASKS


def rand_actions(env, rng, scale=1.0):
    lo, hi = env.single_action_space.low.astype(np.float64), env.single_action_space.high.astype(np.float64)
    return rng.uniform(scale * lo, scale * hi, (env.num_envs, lo.size))


@pytest.mark.parametrize("env_id", TASKS)
def test_spaces_match_gymnasium(env_id):
    env = asac_gpu.VectorEnv(env_id, 3, seed=0)
    ref = gymnasium.make(env_id)
    assert env.single_observation_space == ref.observation_space
    assert env.single_action_space == ref.action_space
    assert env.observation_space.shape == (3,) + ref.observation_space.shape
    assert env.action_space.shape == (3,) + ref.action_space.shape
    assert env.observation_space.dtype == np.float64 and env.action_space.dtype == np.float32
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert env.num_envs == 3 and env.dt == ref.unwrapped.dt and env.frame_skip == ref.unwrapped.frame_skip
    obs, info = env.reset()
    assert info == {} and obs.shape == (3,) + ref.observation_space.shape and obs.dtype == np.float64
    assert obs in env.observation_space
    ref.close()
    env.close()


def test_same_step_autoreset_infos():
    env = asac_gpu.VectorEnv("Hopper-v5", 4, seed=3)
    obs, _ = env.reset()
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(300):
        prev = obs
        obs, rew, term, trunc, infos = env.step(rand_actions(env, rng))
        assert rew.shape == (4,) and rew.dtype == np.float64
        assert term.dtype == np.bool_ and trunc.dtype == np.bool_
        done = term | trunc
        if done.any():
            assert set(infos) >= {"final_obs", "_final_obs"}
            np.testing.assert_array_equal(infos["_final_obs"], done)
            fo = infos["final_obs"]
            assert fo.dtype == object and fo.shape == (4,)
            for i in range(4):
                if done[i]:
                    assert fo[i].shape == (11,) and fo[i].dtype == np.float64
                    assert not np.array_equal(fo[i], obs[i])  # obs[i] is the new episode's first
                    assert env.episode_stats()[1][i] == 0
                else:
                    assert fo[i] is None
            ended += int(done.sum())
        else:
            assert "final_obs" not in infos
        del prev
    assert ended > 0


def test_seeding_and_thread_independence():
    rng = np.random.default_rng(1)
    acts = [rand_actions(asac_gpu.VectorEnv("Walker2d-v5", 6), rng) for _ in range(120)]

    def run(**kw):
        env = asac_gpu.VectorEnv("Walker2d-v5", 6, **kw)
        out = [env.reset()[0]]
        for a in acts:
            o, r, te, tr, _ = env.step(a)
            out += [o, r, te, tr]
        return out

    base = run(seed=5, threads=1)
    for other in (run(seed=5, threads=2), run(seed=5, threads=4), run(seed=5)):
        assert all(np.array_equal(x, y) for x, y in zip(base, other))
    assert not np.array_equal(base[0], run(seed=6, threads=1)[0])
    # reset(seed=s) restarts the streams; reset() afterwards continues them.
    env = asac_gpu.VectorEnv("Walker2d-v5", 6, seed=9)
    o1, _ = env.reset(seed=5)
    o2, _ = env.reset()
    o3, _ = env.reset(seed=5)
    np.testing.assert_array_equal(o1, base[0])
    np.testing.assert_array_equal(o1, o3)
    assert not np.array_equal(o1, o2)
    # The first reset() without a seed uses the constructor's seed.
    np.testing.assert_array_equal(asac_gpu.VectorEnv("Walker2d-v5", 6, seed=5).reset()[0], base[0])


def test_float32_actions_are_widened_exactly():
    rng = np.random.default_rng(2)
    a32 = rand_actions(asac_gpu.VectorEnv("Ant-v5", 2), rng).astype(np.float32)
    e1, e2 = asac_gpu.VectorEnv("Ant-v5", 2, seed=1), asac_gpu.VectorEnv("Ant-v5", 2, seed=1)
    e1.reset(), e2.reset()
    for _ in range(20):
        r1 = e1.step(a32)
        r2 = e2.step(a32.astype(np.float64))
        for x, y in zip(r1[:4], r2[:4]):
            np.testing.assert_array_equal(x, y)
    ints = np.zeros((2, 8), dtype=np.int64)
    e1.step(ints)  # integer actions are converted to float64


def test_get_set_state_roundtrip():
    env = asac_gpu.VectorEnv("HalfCheetah-v5", 2, seed=4)
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(10):
        env.step(rand_actions(env, rng))
    q, v = env.get_state(1)
    assert q.shape == (9,) and v.shape == (9,)
    obs = env.set_state(0, q, v)
    q0, v0 = env.get_state(0)
    np.testing.assert_array_equal(q0, q)
    np.testing.assert_array_equal(v0, v)
    ref = gymnasium.make("HalfCheetah-v5")
    ref.reset(seed=0)
    ref.unwrapped.set_state(q, v)
    np.testing.assert_array_equal(obs, ref.unwrapped._get_obs())
    assert env.get_integration_state(0).ndim == 1


def test_gymnasium_env_checker_parts():
    """gymnasium.utils.env_checker.check_env takes a gymnasium.Env; every part of it that
    applies to a VectorEnv is run here (spaces, reset return type, seeded-reset determinism,
    options, observations in the space, data not reused across calls)."""
    env = asac_gpu.VectorEnv("Hopper-v5", 1, seed=0)
    for sp in (env.single_action_space, env.action_space):
        ec.check_action_space(sp)
        ec.check_space_limit(sp, "action")
    for sp in (env.single_observation_space, env.observation_space):
        ec.check_observation_space(sp)
        ec.check_space_limit(sp, "observation")
    ec.check_seed_deprecation(env)
    ec.check_reset_return_info_deprecation(env)
    ec.check_reset_return_type(env)
    ec.check_reset_seed_determinism(env)
    ec.check_reset_options(env)
    from gymnasium.utils.passive_env_checker import env_reset_passive_checker

    env_reset_passive_checker(env)
    ec.check_returned_data_not_reused(env)  # with num_envs=1 its `terminated or truncated` is defined
    # step determinism, the vector form of ec.check_step_determinism
    env3 = asac_gpu.VectorEnv("Hopper-v5", 3)
    env3.action_space.seed(123)
    a = env3.action_space.sample()
    env3.reset(seed=123)
    s1 = env3.step(a)
    env3.reset(seed=123)
    s2 = env3.step(a)
    for x, y in zip(s1[:4], s2[:4]):
        np.testing.assert_array_equal(x, y)
    assert not s1[3].any()
    # and across steps: returned arrays are fresh
    o1 = env3.step(a)[0]
    o2 = env3.step(a)[0]
    assert not np.shares_memory(o1, o2)


def test_gymnasium_vector_wrappers():
    env = gymnasium.wrappers.vector.RecordEpisodeStatistics(asac_gpu.VectorEnv("InvertedPendulum-v5", 4, seed=1))
    env = gymnasium.wrappers.vector.NormalizeReward(env)  # stateful, same-step aware
    env = gymnasium.wrappers.vector.ClipAction(env)
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    seen = 0
    for _ in range(100):
        obs, rew, term, trunc, infos = env.step(rng.uniform(-6, 6, (4, 1)))
        assert obs.dtype == np.float64 and rew.shape == (4,)
        if "episode" in infos:
            seen += int(infos["_episode"].sum())
            np.testing.assert_array_equal(infos["_episode"], term | trunc)
            assert np.all(infos["episode"]["l"][infos["_episode"]] >= 1)
    assert seen > 0
    # Gymnasium 1.4.0's observation wrappers refuse SAME_STEP envs, its own SyncVectorEnv too:
    sync = gymnasium.make_vec("InvertedPendulum-v5", 2, vectorization_mode="sync", vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP})
    for e in (sync, asac_gpu.VectorEnv("InvertedPendulum-v5", 2)):
        with pytest.raises(ValueError, match="NEXT_STEP or DISABLED"):
            gymnasium.wrappers.vector.DtypeObservation(e, np.float32)


def test_bad_input_raises():
    with pytest.raises(ValueError, match="unknown env id 'Hopper-v4'.*Hopper-v5"):
        asac_gpu.VectorEnv("Hopper-v4", 2)
    with pytest.raises(ValueError, match="num_envs"):
        asac_gpu.VectorEnv("Hopper-v5", 0)
    with pytest.raises(ValueError, match="num_envs"):
        asac_gpu.VectorEnv("Hopper-v5", 10**9)
    with pytest.raises(ValueError, match="num_envs"):
        asac_gpu.VectorEnv("Hopper-v5", 2.5)
    with pytest.raises(ValueError, match="threads"):
        asac_gpu.VectorEnv("Hopper-v5", 2, threads=0)
    with pytest.raises(ValueError, match="seed"):
        asac_gpu.VectorEnv("Hopper-v5", 2, seed=-1)
    env = asac_gpu.VectorEnv("Hopper-v5", 2)
    obs, _ = env.reset()
    with pytest.raises(ValueError, match=r"shape \(num_envs, act_dim\) = \(2, 3\)"):
        env.step(np.zeros((2, 4)))
    with pytest.raises(ValueError, match=r"shape"):
        env.step(np.zeros(6))
    with pytest.raises(ValueError, match="dtype"):
        env.step(np.array([["a", "b", "c"]] * 2))
    with pytest.raises(ValueError, match="dtype"):
        env.step(np.zeros((2, 3), dtype=complex))
    bad = np.zeros((2, 3))
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"action of env 1 \(dim 2\) is not finite"):
        env.step(bad)
    bad32 = bad.astype(np.float32)
    bad32[1, 2] = np.inf
    with pytest.raises(ValueError, match="not finite"):
        env.step(bad32)
    np.testing.assert_array_equal(env.observations(), obs)  # nothing changed
    with pytest.raises(IndexError, match="out of range"):
        env.get_state(2)
    with pytest.raises(IndexError, match="out of range"):
        env.get_state(-1)
    with pytest.raises(IndexError):
        env.set_state(5, np.zeros(6), np.zeros(6))
    with pytest.raises(ValueError, match="nq = 6"):
        env.set_state(0, np.zeros(5), np.zeros(6))
    with pytest.raises(ValueError, match=r"qvel\[3\] is not finite"):
        env.set_state(0, np.zeros(6), np.array([0, 0, 0, np.nan, 0, 0]))
    with pytest.raises(ValueError, match="1-D"):
        env.set_state(0, np.zeros((2, 3)), np.zeros(6))
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed="x")
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"x": 1})
    env.step(np.zeros((2, 3)))  # still fine after all that
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.step(np.zeros((2, 3)))
    env.close()  # closing twice is allowed
    del env
    gc.collect()


def test_rust_panic_becomes_runtime_error():
    from asac_gpu import _native

    with pytest.raises(RuntimeError, match="internal error in asac_gpu .*boom"):
        _native._panic_for_tests("boom")
    # the interpreter and the module carry on
    env = asac_gpu.VectorEnv("InvertedPendulum-v5", 1)
    env.step(np.zeros((1, 1)))
