"""The Gymnasium environment ``pierflow/Navigation-v0`` (pierflow.env.gym_env): API, spaces, and the
same outcome as the benchmark's episode runner for the same controller and case."""
import json
import subprocess
import sys
import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import pierflow  # noqa: E402
from pierflow.config import DT, OBS_DIM, V_MAX, W_MAX, H  # noqa: E402
from pierflow.env import protocol as protocols  # noqa: E402
from pierflow.env import scenarios  # noqa: E402
from pierflow.env.gym_env import OBS_HIGH, OBS_LOW, EnvError, NavigationEnv  # noqa: E402
from pierflow.env.sim import run_episode  # noqa: E402
from pierflow.errors import PierflowError  # noqa: E402


def _check(env):
    from gymnasium.utils.env_checker import check_env
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    # the only advice we accept: the documented infinite bounds, and no render modes to try
    left = [str(w.message) for w in caught
            if "infinity" not in str(w.message) and "render" not in str(w.message)]
    assert not left, left


def test_check_env_single_commands():
    env = NavigationEnv()
    assert env.action_space.shape == (3,) and env.observation_space.shape == (OBS_DIM,)
    np.testing.assert_array_equal(env.action_space.high, [V_MAX, V_MAX, W_MAX])
    _check(env)


def test_check_env_chunks():
    env = NavigationEnv(chunk=True)
    assert env.action_space.shape == (H, 3) and env.execute_steps == 2
    _check(env)


def test_make_after_import_pierflow():
    """Registered by ``import pierflow`` whichever of the two is imported first, and lazily."""
    code = ("import sys, pierflow; assert 'gymnasium' not in sys.modules and 'torch' not in sys.modules; "
            "import gymnasium; assert 'pierflow.env.gym_env' not in sys.modules; "
            "env = gymnasium.make('pierflow/Navigation-v0', family='val', chunk=True); "
            "obs, info = env.reset(seed=4); assert obs.shape == (24,) and info['scenario'] == 'val-0000004'; "
            "print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
    env = gym.make("pierflow/Navigation-v0")          # gymnasium imported before pierflow here
    obs, info = env.reset(seed=0)
    assert info["scenario"] == "eval-0000000" and obs in env.observation_space
    env.close()


def test_observation_is_s_t_within_bounds():
    env = NavigationEnv(family="train")
    obs, info = env.reset(seed=7)
    np.testing.assert_array_equal(obs, env.view().obs.astype(np.float32))
    assert info["outcome"] is None and info["scenario"] == scenarios.sample(7, "train").id
    assert np.all(OBS_LOW <= obs) and np.all(obs <= OBS_HIGH)
    obs, *_ = env.step(np.array([5.0, -5.0, 5.0]))          # saturated by the chassis
    np.testing.assert_array_equal(obs[-3:], np.float32([V_MAX, -V_MAX, W_MAX]))
    assert obs in env.observation_space


def _drive(env, ctrl, index, chunk):
    obs, info = env.reset(seed=index)
    ctrl.reset(env.scenario)
    while True:
        plan = ctrl.plan(env.view())
        obs, reward, terminated, truncated, info = env.step(plan.chunk if chunk else plan.chunk[0])
        if terminated or truncated:
            assert terminated == (info["outcome"] in ("success", "collision"))
            assert truncated == (info["outcome"] == "timeout")
            return info


def _same_as_run_episode(ctrl, chunk, execute_steps):
    env = NavigationEnv(family="eval", chunk=chunk, execute_steps=execute_steps if chunk else None)
    for i in range(3):
        info = _drive(env, ctrl, i, chunk)
        res = run_episode(scenarios.sample(i, "eval"), ctrl, execute_steps=execute_steps)
        assert (info["outcome"], info["time_s"]) == (res.outcome, res.time_s), i
        assert info["min_clearance_m"] == res.min_clearance_m and info["path_m"] == res.path_m


def test_mpc_through_env_equals_run_episode():
    """MPC replanning every step, one command per env step."""
    _same_as_run_episode(pierflow.load_controller("mpc"), chunk=False, execute_steps=1)


def test_pierflow_through_env_equals_run_episode():
    """PIER-Flow in chunk mode: the first E = 2 commands of each chunk per env step, as run_episode."""
    ctrl = pierflow.load_controller("pierflow")
    assert ctrl.execute_steps == 2
    _same_as_run_episode(ctrl, chunk=True, execute_steps=2)


def test_outcomes_rewards_and_info():
    # standing still ends in a timeout at the protocol's limit: truncated, with the timeout penalty
    env = NavigationEnv(family="eval")
    env.reset(seed=0)
    steps, total = 0, 0.0
    while True:
        obs, r, term, trunc, info = env.step(np.zeros(3))
        steps, total = steps + 1, total + r
        if term or trunc:
            break
    limit = protocols.get("paper").max_time_s
    assert (term, trunc, info["outcome"]) == (False, True, "timeout")
    assert info["time_s"] == pytest.approx(limit) and steps == round(limit / DT)
    assert info["frozen"] and r < -4.0                      # progress ~0 minus the penalty of 5
    with pytest.raises(EnvError, match="reset"):
        env.step(np.zeros(3))
    # driving straight at the goal through the obstacles collides: terminated, clearance < 0
    goal = pierflow.load_controller("goal")
    hits = []
    for i in range(6):
        info = _drive(env, goal, i, chunk=False)
        if info["outcome"] == "collision":
            hits.append(info)
    assert hits and all(h["clearance_m"] < 0 and h["min_clearance_m"] < 0 for h in hits)
    # a success earns the bonus; the progress terms add up to the distance travelled towards the goal
    env = NavigationEnv(family="eval", chunk=True)
    obs, info = env.reset(seed=1)
    d0, total, ctrl = float(obs[0]), 0.0, pierflow.load_controller("mpc")
    ctrl.reset(env.scenario)
    while True:
        obs, r, term, trunc, info = env.step(ctrl.plan(env.view()).chunk[:H])
        total += r
        if term or trunc:
            break
    assert info["outcome"] == "success" and info["steps"] >= 1
    assert total == pytest.approx(d0 - float(obs[0]) + 10.0, abs=1e-5)


def test_given_scenarios(tmp_path):
    case = scenarios.sample(5, "val")
    env = NavigationEnv()
    obs_a, info = env.reset(options={"scenario": case})
    assert info["scenario"] == case.id
    path = scenarios.save(tmp_path / "cases.json", [scenarios.sample(4, "val"), case])
    obs_b, info = env.reset(options={"scenario": str(path), "index": 1})
    obs_c, _ = env.reset(options={"scenario": case.to_dict()})
    obs_d, _ = env.reset(options={"scenario": json.loads(path.read_text()), "index": 1})
    for o in (obs_b, obs_c, obs_d):
        np.testing.assert_array_equal(obs_a, o)
    # the protocol's time limit replaces the file's own, as in bench
    long = dict(case.to_dict(), max_time_s=99.0)
    env.reset(options={"scenario": long})
    assert env.scenario.max_time_s == protocols.get("paper").max_time_s
    env15 = NavigationEnv(protocol="lenient-15s")
    env15.reset(seed=0)
    assert env15.scenario.max_time_s == 15.0


@pytest.mark.parametrize("kwargs, match", [
    ({"family": "test"}, "family 'test'"),
    ({"execute_steps": 0, "chunk": True}, "execute_steps"),
    ({"execute_steps": 2}, "chunk=True"),
    ({"protocol": "strict"}, "unknown protocol"),
    ({"bonus": 1.0}, "bonus"),
])
def test_bad_constructor_arguments(kwargs, match):
    with pytest.raises(PierflowError, match=match):
        NavigationEnv(**kwargs)


def test_bad_actions_and_options(tmp_path):
    env = NavigationEnv()
    with pytest.raises(EnvError, match="reset"):
        env.step(np.zeros(3))
    env.reset(seed=0)
    with pytest.raises(EnvError, match=r"shape \(3,\), got shape \(20, 3\)"):
        env.step(np.zeros((H, 3)))
    with pytest.raises(EnvError, match="numbers"):
        env.step(["fast", 0, 0])
    chunky = NavigationEnv(chunk=True)
    chunky.reset(seed=0)
    with pytest.raises(EnvError, match=r"20 x 3 chunk.*got shape \(3,\)"):
        chunky.step(np.zeros(3))
    bad = scenarios.sample(0, "eval").to_dict()
    del bad["goal"]["theta"]
    with pytest.raises(scenarios.ScenarioError, match="goal: missing field 'theta'"):
        env.reset(options={"scenario": bad})
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(scenarios.ScenarioError, match="not valid JSON"):
        env.reset(options={"scenario": tmp_path / "broken.json"})
    with pytest.raises(EnvError, match="index"):
        env.reset(options={"scenario": scenarios.sample(0, "eval"), "index": 3})
    with pytest.raises(EnvError, match="unknown option"):
        env.reset(options={"case": 1})
    with pytest.raises(EnvError, match="must be a Scenario"):
        env.reset(options={"scenario": 42})
    fast = scenarios.sample(0, "eval").to_dict()
    fast["start"]["vx"] = 1.5
    with pytest.raises(EnvError, match="'vx' = 1.5 exceeds the chassis limit"):
        env.reset(options={"scenario": fast})
    overlap = scenarios.sample(0, "eval").to_dict()
    overlap["obstacles"][0].update(x=overlap["start"]["x"], y=overlap["start"]["y"])
    with pytest.raises(protocols.ProtocolError, match="starts overlapping"):
        env.reset(options={"scenario": overlap})
    with pytest.raises(EnvError, match="seed"):
        env.reset(seed=10**9)
