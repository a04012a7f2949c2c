import math

import numpy as np
import pytest
import torch

from pierflow.env.kinematics import f_kin, rollout


def test_straight_line_forward():
    a = np.tile([1.0, 0.0, 0.0], (20, 1))
    p = rollout(a, dt=0.05)
    assert p.shape == (20, 3)
    np.testing.assert_allclose(p[:, 0], 0.05 * np.arange(1, 21))
    np.testing.assert_allclose(p[:, 1:], 0.0)


def test_sideways_at_heading_quarter_turn():
    # body-frame v_y at heading pi/2 moves the robot along -x in the world
    p = rollout(np.array([[0.0, 1.0, 0.0]] * 4), dt=0.5, pose0=[1.0, 2.0, math.pi / 2])
    np.testing.assert_allclose(p[-1], [1.0 - 2.0, 2.0, math.pi / 2], atol=1e-12)


def test_rotation_uses_heading_before_the_step():
    # hand-derived: step 1 uses theta_0 = 0, step 2 uses theta_1 = w dt
    dt, w = 0.1, 2.0
    p = rollout(np.array([[1.0, 0.0, w], [1.0, 0.0, w]]), dt=dt)
    np.testing.assert_allclose(p[0], [dt, 0.0, w * dt])
    np.testing.assert_allclose(p[1], [dt + dt * math.cos(w * dt), dt * math.sin(w * dt), 2 * w * dt])


def test_matches_a_plain_loop_batched():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 7, 3))
    pose0 = rng.normal(size=(5, 3))
    out = rollout(a, dt=0.05, pose0=pose0)
    for b in range(5):
        x, y, th = pose0[b]
        for h in range(7):
            vx, vy, w = a[b, h]
            x, y, th = (x + (vx * math.cos(th) - vy * math.sin(th)) * 0.05,
                        y + (vx * math.sin(th) + vy * math.cos(th)) * 0.05, th + w * 0.05)
            np.testing.assert_allclose(out[b, h], [x, y, th], atol=1e-12)


def test_torch_same_values_and_type():
    a = np.random.default_rng(1).normal(size=(3, 20, 3))
    t = rollout(torch.tensor(a))
    assert isinstance(t, torch.Tensor)
    np.testing.assert_allclose(t.numpy(), rollout(a), atol=1e-12)


def test_torch_gradient_matches_finite_differences():
    a = torch.tensor(np.random.default_rng(2).normal(size=(1, 6, 3)), dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: rollout(x, pose0=torch.tensor([0.3, -0.2, 0.4], dtype=torch.float64)),
                                    (a,), eps=1e-6, atol=1e-6)


def test_bad_shape_is_refused():
    with pytest.raises(ValueError, match="shape"):
        rollout(np.zeros((20, 2)))


def test_f_kin_one_step():
    s = np.array([0.0, 0.0, math.pi / 2, 0.3, 0.0, 0.0])
    out = f_kin(s, np.array([1.0, 0.0, 0.5]), dt=0.1)
    np.testing.assert_allclose(out, [0.0, 0.1, math.pi / 2 + 0.05, 1.0, 0.0, 0.5], atol=1e-12)
    tout = f_kin(torch.tensor(s), torch.tensor([1.0, 0.0, 0.5]), dt=0.1)
    np.testing.assert_allclose(tout.numpy(), out, atol=1e-12)
