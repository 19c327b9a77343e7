"""The paper's metric on the fixed test set: average episode length and success, with records."""

from __future__ import annotations

import numpy as np
import pytest

from april.envs import make
from april.envs.policies import random_action
from april.evaluate import evaluate, oracle_policy, rollout_sim


@pytest.fixture(scope="module")
def reach():
    env = make("reach", render=False)
    yield env
    env.close()


def test_oracle_is_near_the_physical_floor_and_random_is_far(reach) -> None:
    oracle = evaluate(reach, oracle_policy, episodes=20, seed=10_000)
    assert oracle.success_rate == 1.0
    assert 2.0 <= oracle.avg_len <= 3.5
    rng = np.random.default_rng(0)
    rand = evaluate(reach, lambda s: random_action(rng, len(s)), episodes=10, seed=10_000)
    assert rand.avg_len > 20.0  # failures count T = 50
    assert np.all(rand.lengths[~rand.success] == 50)


def test_the_test_set_is_fixed_by_its_seed(reach) -> None:
    a = evaluate(reach, oracle_policy, episodes=8, seed=123, record=True)
    b = evaluate(reach, oracle_policy, episodes=8, seed=123, record=True)
    np.testing.assert_array_equal(a.lengths, b.lengths)
    assert [r.goal for r in a.records] == [r.goal for r in b.records]
    c = evaluate(reach, oracle_policy, episodes=8, seed=999, record=True)
    assert [r.goal for r in a.records] != [r.goal for r in c.records]


def test_records_carry_what_the_viewer_replays(reach) -> None:
    res = evaluate(reach, oracle_policy, episodes=3, seed=10_000, record=True, record_frames=1)
    assert len(res.records) == 3
    for i, rec in enumerate(res.records):
        t = rec.length
        assert rec.phase == "eval" and rec.success
        assert len(rec.states) == t + 1 and len(rec.qpos) == t + 1
        assert len(rec.actions) == t and len(rec.rewards) == t
        assert rec.rewards[-1] == 0.0 and all(r == -1.0 for r in rec.rewards[:-1])
        np.testing.assert_allclose(rec.states[0][3:], rec.goal)
        assert rec.obstacle is None
        if i == 0:
            assert rec.frames is not None and rec.frames.shape[0] == t + 1 and rec.frames.dtype == np.uint8
        else:
            assert rec.frames is None
        assert "frames" not in rec.to_json()


def test_sim_rollouts_share_the_episode_batch_shape(reach) -> None:
    batch, records = rollout_sim(reach, oracle_policy, [1, 2, 3])
    assert batch.states.shape == (3, 51, 6) and batch.actions.shape == (3, 50, 3)
    assert batch.success.all() and records == []
    j = int(batch.lengths[0])
    np.testing.assert_array_equal(batch.states[0, j:], np.broadcast_to(batch.states[0, j], (51 - j, 6)))
    np.testing.assert_allclose(
        batch.rewards[0, :j],
        reach.compute_reward(batch.states[0, 1 : j + 1, :3], batch.states[0, 1 : j + 1, 3:]),
    )


def test_sim_rollouts_can_return_the_policy_inputs(reach) -> None:
    """inputs=True: the batch holds what ``observe`` made (the latent variants train on it), the
    records still hold s̄, and the episodes are the ones an s̄ rollout gives."""

    def observe(obs: dict[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([obs["state"], [obs["state"][0] * 2.0, -1.0]])

    def policy(x: np.ndarray) -> np.ndarray:
        assert x.shape == (1, 8)
        return oracle_policy(x[:, :6])

    plain, _ = rollout_sim(reach, oracle_policy, [1, 2, 3])
    batch, records = rollout_sim(reach, policy, [1, 2, 3], observe, record=True, inputs=True)
    assert batch.states.shape == (3, 51, 8)
    np.testing.assert_array_equal(batch.lengths, plain.lengths)
    np.testing.assert_allclose(batch.states[:, :, :6], plain.states)  # padded past the end alike
    np.testing.assert_allclose(batch.states[:, :, 6], 2.0 * plain.states[:, :, 0])
    assert np.all(batch.states[:, :, 7] == -1.0)
    for rec, j in zip(records, batch.lengths, strict=True):
        np.testing.assert_allclose(rec.states, plain.states[rec.index, : j + 1])


def test_obstacle_pose_is_recorded() -> None:
    env = make("reach_obstacle", render=False)
    try:
        res = evaluate(env, oracle_policy, episodes=2, seed=10_000, record=True)
    finally:
        env.close()
    for rec in res.records:
        assert (
            rec.obstacle is not None and len(rec.obstacle["pos"]) == 3 and len(rec.obstacle["half_size"]) == 3
        )


def test_zero_episodes_is_refused(reach) -> None:
    with pytest.raises(ValueError, match="budget.eval_episodes"):
        evaluate(reach, oracle_policy, episodes=0)


@pytest.mark.parametrize(("with_gt", "hold"), [(False, False), (True, False), (False, True), (True, True)])
def test_perceived_runs_record_the_latent_they_acted_on(with_gt: bool, hold: bool) -> None:
    """EpisodeRecord.perceived is φ_enc(o_t) per step: the viewer's perceived markers and decoder.

    With ``hold`` the policy's input dims 6: are the episode's first-frame encoding at every step
    (a new one each episode), while the record still holds each frame's own encoding.
    """
    import torch

    from april.config import PerceptionConfig
    from april.perception import AutoEncoder, PerceptionModel
    from april.variants import PerceivedObserver

    torch.manual_seed(0)
    cfg = PerceptionConfig(n=8, m=6, channels=(8, 8, 8, 8), hidden=16)
    model = PerceptionModel(
        AutoEncoder(cfg, 64), np.zeros(6), np.ones(6), np.zeros((6, 2)), np.zeros(8), np.ones(8)
    )
    env = make("reach", render=True)
    seen: list[np.ndarray] = []

    def policy(x: np.ndarray) -> np.ndarray:
        seen.append(x[0].copy())  # also the inputs of the second episode, after the first's
        if hold:  # away from every goal: long episodes, along which the frames' encodings move
            return np.full((1, 3), -0.2)
        return oracle_policy(x[:, :6]) if with_gt else np.full((1, 3), 0.3)

    try:
        res = evaluate(
            env,
            policy,
            episodes=2,
            seed=10_001,  # (10_000's goal is reached at the reset)
            observe=PerceivedObserver(model, with_gt, hold=hold),
            record=True,
            record_frames=1,
        )
    finally:
        env.close()
    rec = res.records[0]
    perceived = np.asarray(rec.perceived)
    assert perceived.shape == (rec.length + 1 if rec.success else 51, 8)
    np.testing.assert_allclose(perceived, model.encode(rec.frames), atol=1e-5)  # the frames it saw
    offset = 0
    for r in res.records:  # the inputs each episode's policy calls saw, against its record
        lat = np.asarray(r.perceived)[: len(r.actions)]
        expected = np.concatenate([np.asarray(r.states)[: len(r.actions)], lat], 1) if with_gt else lat
        if hold:
            expected[:, 6:] = expected[0, 6:]  # the first frame's, re-held at every reset
        np.testing.assert_allclose(np.stack(seen[offset : offset + len(r.actions)]), expected, atol=1e-5)
        offset += len(r.actions)
    if hold:
        assert all(len(r.actions) >= 3 for r in res.records)
        assert np.ptp(np.asarray(res.records[0].perceived)[:, -2:], axis=0).max() > 1e-3  # so held ≠ own
    assert res.records[1].perceived is not None and res.records[1].frames is None
    assert (
        evaluate(make("reach", render=False), oracle_policy, episodes=1, record=True).records[0].perceived
        is None
    )
