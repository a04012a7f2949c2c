"""The package a course installs: a wheel built from this checkout, installed in a fresh venv
outside it, plans with every shipped controller's weights (they travel inside the wheel)."""
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

import pierflow

REPO = Path(pierflow.__file__).resolve().parent.parent
SHIPPED_CONTROLLERS = ["pierflow", "pierflow-action-only", "bc", "ddpm", "ddim", "pierflow-fp32"]

# planning one chunk of one case with each controller, run by the installed package
PROBE = """
import json, sys
import numpy as np
import pierflow
from pierflow import load_controller, scenarios
from pierflow.config import DATA_DIR
from pierflow.env.controller import View
s = scenarios.sample(0, "eval")
view = View.from_world(0.0, s.start, s.goal, s.obstacles_at(0.0))
out = {"file": pierflow.__file__, "data": str(DATA_DIR), "chunks": {}}
for name in sys.argv[1:]:
    plan = load_controller(name).plan(view)
    out["chunks"][name] = [list(np.shape(plan.chunk)), bool(np.isfinite(plan.chunk).all())]
print(json.dumps(out))
"""


def _copy_of_the_checkout(dst: Path) -> Path:
    """The files git would put in a clone (tracked, and new ones not ignored), so no stale build/ leaks in."""
    files = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                           capture_output=True, check=True).stdout.decode().split("\0")
    for f in filter(None, files):
        src = REPO / f
        if src.is_file():
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / f)
    return dst


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    src = _copy_of_the_checkout(tmp_path_factory.mktemp("clone"))
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation",
                        "--no-index", "--quiet", "-w", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    (whl,) = out.glob("pierflow-*.whl")
    return whl


def test_the_wheel_carries_the_shipped_data(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for ck in sorted((REPO / "data" / "checkpoints").glob("*")):
        assert f"pierflow/_data/checkpoints/{ck.name}" in names
    assert "pierflow/_data/sample_dataset.npz" in names
    assert "pierflow/eval/studies/__init__.py" in names


def test_an_installed_wheel_plans_outside_the_checkout(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    # the fresh venv reuses this venv's installed packages (torch, onnxruntime, ...) without their
    # .pth hooks, so it neither downloads anything nor sees the editable checkout
    (site / "reuse.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    r = subprocess.run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", "--quiet", str(wheel)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PIERFLOW_DATA")}
    r = subprocess.run([str(py), "-c", PROBE, *SHIPPED_CONTROLLERS], cwd=work, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert Path(got["file"]).is_relative_to(site) and not Path(got["file"]).is_relative_to(REPO)
    assert Path(got["data"]) == site / "pierflow" / "_data"
    assert got["chunks"] == {name: [[pierflow.config.H, 3], True] for name in SHIPPED_CONTROLLERS}


def test_the_data_location_checkout_and_override(tmp_path):
    code = "from pierflow.config import DATA_DIR, RESULTS_DIR; print(DATA_DIR); print(RESULTS_DIR)"
    env = {k: v for k, v in os.environ.items() if k != "PIERFLOW_DATA"}
    here = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert here.stdout.split() == [str(REPO / "data"), str(REPO / "results")]
    there = subprocess.run([sys.executable, "-c", code], env=dict(env, PIERFLOW_DATA=str(tmp_path)),
                           capture_output=True, text=True, check=True)
    assert there.stdout.split()[0] == str(tmp_path.resolve())
