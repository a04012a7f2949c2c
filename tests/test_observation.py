import math

import numpy as np
import torch

from pierflow.config import DUMMY_DIST, OBS_DIM, R_ROB, K
from pierflow.env.observation import body_obstacles, observe, observe_torch


def _world(rng, n=4):
    state = np.r_[rng.uniform(-1, 1, 2), rng.uniform(-math.pi, math.pi), rng.uniform(-0.5, 0.5, 3)]
    goal = np.r_[rng.uniform(2, 4, 2), 0.3]
    obst = np.c_[rng.uniform(-2, 3, (n, 2)), rng.uniform(-1, 1, (n, 2)), rng.uniform(0.2, 0.3, n)]
    return state, goal, obst


def _transform(state, goal, obst, phi, shift):
    c, s = math.cos(phi), math.sin(phi)
    R = np.array([[c, -s], [s, c]])
    st = state.copy()
    st[:2] = R @ state[:2] + shift
    st[2] = state[2] + phi
    g = goal.copy()
    g[:2] = R @ goal[:2] + shift
    o = obst.copy()
    o[:, :2] = obst[:, :2] @ R.T + shift
    o[:, 2:4] = obst[:, 2:4] @ R.T
    return st, g, o


def test_shape_and_goal_features():
    obs, threats = observe(np.array([0, 0, 0, 0.1, 0.2, 0.0]), [3.0, 4.0, 0.0], np.zeros((0, 5)), [0.5, 0, 0])
    assert obs.shape == (OBS_DIM,) and threats.shape == (K, 5)
    np.testing.assert_allclose(obs[:6], [5.0, 0.6, 0.8, 0.1, 0.2, 0.0])
    np.testing.assert_allclose(obs[-3:], [0.5, 0, 0])
    # fewer obstacles than K: documented dummies
    for j in range(K):
        np.testing.assert_allclose(obs[6 + 5 * j: 11 + 5 * j], [DUMMY_DIST, -1, 0, 0, 0])


def test_rotating_and_translating_the_world_changes_nothing():
    rng = np.random.default_rng(0)
    for _ in range(20):
        state, goal, obst = _world(rng)
        a, _ = observe(state, goal, obst)
        b, _ = observe(*_transform(state, goal, obst, rng.uniform(-3, 3), rng.uniform(-5, 5, 2)))
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_obstacle_features_hand_computed():
    # robot at origin facing +y, obstacle 1 m ahead (world (0, 1)), radius 0.25, moving towards it
    obs, threats = observe(np.array([0, 0, math.pi / 2, 0, 0, 0]), [0, 5, 0], np.array([[0, 1.0, 0, -0.5, 0.25]]))
    np.testing.assert_allclose(obs[6:11], [1.0 - R_ROB - 0.25, 1.0, 0.0, -0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(threats[0], [1.0, 0.0, -0.5, 0.0, 0.25], atol=1e-12)


def test_most_threatening_first():
    # a far obstacle on a collision course beats a nearer one moving away
    state = np.array([0, 0, 0, 0, 0, 0.0])
    obst = np.array([[1.2, 0.0, 1.0, 0.0, 0.2],     # near, moving away
                     [2.0, 0.0, -2.0, 0.0, 0.2],    # farther, incoming fast
                     [0.0, 3.0, 0.0, 0.0, 0.2]])    # static, to the side
    _, threats = observe(state, [5, 0, 0], obst)
    np.testing.assert_allclose(threats[0, :2], [2.0, 0.0])
    np.testing.assert_allclose(threats[1, :2], [1.2, 0.0])


def test_body_obstacles_are_every_threat_unranked_and_uncut():
    """All n perceived obstacles in the body frame: the K threats are among them, row for row."""
    state, goal, obst = _world(np.random.default_rng(5), n=6)
    _, threats = observe(state, goal, obst)
    body = body_obstacles(state, obst)
    assert body.shape == (6, 5)
    for row in threats:                                  # each threat is one of the six, exactly
        assert np.isclose(body, row, atol=1e-12).all(-1).any()
    np.testing.assert_allclose(body[:, 4], obst[:, 4])
    masked = body_obstacles(state, obst, mask=np.array([True] * 5 + [False]))
    np.testing.assert_allclose(masked[:5], body[:5])
    assert masked[5, 4] == 0.0 and masked[5, 0] < -DUMMY_DIST   # absent: far behind, radius 0
    assert body_obstacles(state, obst[:1]).shape == (K, 5)       # padded up to K like the threats
    batched = body_obstacles(np.stack([state, state]), np.stack([obst, obst]))
    np.testing.assert_allclose(batched[1], body)


def test_mask_hides_padding_rows():
    state, goal, obst = _world(np.random.default_rng(3), n=2)
    padded = np.vstack([obst, [[0.1, 0.1, 0, 0, 0.3]]])
    a, _ = observe(state, goal, obst)
    b, _ = observe(state, goal, padded, mask=np.array([True, True, False]))
    np.testing.assert_allclose(a, b)


def test_numpy_and_torch_agree_batched():
    rng = np.random.default_rng(4)
    worlds = [_world(rng, n=5) for _ in range(8)]
    S, G, O = (np.stack(x) for x in zip(*worlds))
    U = rng.normal(size=(8, 3))
    mask = rng.uniform(size=(8, 5)) > 0.3
    a, ta = observe(S, G, O, U, mask)
    b, tb = observe_torch(*(torch.tensor(x) for x in (S, G, O, U)), mask=torch.tensor(mask))
    np.testing.assert_allclose(a, b.numpy(), atol=1e-10)
    np.testing.assert_allclose(ta, tb.numpy(), atol=1e-10)
