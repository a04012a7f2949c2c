"""The profiles of ``reproduce`` are typed: ``--set key=value`` reads the value as its setting's type,
and a bad key or value is one clear line."""
import dataclasses
import subprocess
import sys

import pytest

from pierflow import reproduce
from pierflow.cli import main
from pierflow.reproduce.profiles import BroadProfile, PaperProfile, ReferenceProfile


def test_each_profile_is_a_dataclass_of_its_kind():
    kinds = {"reference": ReferenceProfile, "quick": PaperProfile, "full": PaperProfile, "broad": BroadProfile}
    assert {n: type(p) for n, p in reproduce.PROFILES.items()} == kinds
    full = reproduce.PROFILES["full"]
    assert full["batch_size"] == full.batch_size == 512 and full.get("family", "paper") == "paper"
    assert dict(full) == dataclasses.asdict(full) and "epochs" not in reproduce.PROFILES["reference"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        full.epochs = 1                                    # a profile is changed by --set, not in place


@pytest.mark.parametrize("text, value", [("epochs=7", 7), ("lr=0.01", 0.01), ("lr=1", 1.0), ("confirm=false", False),
                                         ("steps=1,3", (1, 3)), ("steps=[2, 4]", (2, 4)),
                                         ("controllers=cbf,bc", ("cbf", "bc"))])
def test_set_reads_each_value_as_its_settings_type(text, value):
    key, raw = text.split("=", 1)
    got = reproduce._settings("full", {key: raw})[key]
    assert got == value and type(got) is type(value)


def test_set_takes_python_values_as_well():
    cfg = reproduce._settings("broad", {"rollouts": 8, "select_on": "", "std_floor": 0})
    assert (cfg.rollouts, cfg.select_on, cfg.std_floor) == (8, "", 0.0) and isinstance(cfg, BroadProfile)


@pytest.mark.parametrize("profile, text, says", [
    ("quick", "epochs=abc", "--set epochs=abc: epochs takes an integer, not 'abc'"),
    ("quick", "epochs=1.5", "epochs takes an integer"),
    ("quick", "lr=fast", "lr takes a number, not 'fast'"),
    ("full", "confirm=maybe", "confirm takes true or false"),
    ("quick", "steps=1,x", "steps takes a comma-separated list of integers"),
    ("reference", "epochs=abc", "profile reference has no setting 'epochs'"),
    ("quick", "bogus=1", "profile quick has no setting 'bogus'"),
])
def test_a_bad_setting_names_its_key_and_value(profile, text, says):
    key, raw = text.split("=", 1)
    with pytest.raises(reproduce.ReproduceError, match="^--set ") as err:
        reproduce._settings(profile, {key: raw})
    assert says in str(err.value) and "\n" not in str(err.value)


def test_the_command_line_says_a_bad_setting_in_one_line(capsys):
    assert main(["reproduce", "--profile", "quick", "--set", "epochs=abc"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: --set epochs=abc: epochs takes an integer, not 'abc'"


def test_python_m_pierflow_reproduce_set_epochs_abc_is_one_line_and_no_traceback(tmp_path):
    """As a user types it (the default profile has no epochs: it trains nothing)."""
    run = subprocess.run([sys.executable, "-m", "pierflow", "reproduce", "--root", str(tmp_path), "--set", "epochs=abc"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode != 0 and "Traceback" not in run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --set epochs=abc:"), run.stderr
