"""The exported meshcat page renders in headless Chromium and shows the scene (not a blank page).

Skipped with a reason when no Chromium is installed; ``PIERFLOW_REQUIRE_BROWSER=1`` (CI) turns
the skip into a failure.  ``PIERFLOW_CHROMIUM`` may name the browser binary.
"""
import os
import shutil
import subprocess
import tempfile

import numpy as np
import pytest

from pierflow.deploy import scene
from pierflow.deploy.latency_models import Constant
from pierflow.deploy.loop import deploy
from pierflow.deploy.scenarios import scenario
from pierflow.env.controller import GoToGoal, Plan

pytestmark = pytest.mark.browser


def _chromium():
    names = [os.environ.get("PIERFLOW_CHROMIUM", ""), "chromium", "chromium-browser", "google-chrome",
             "google-chrome-stable"]
    for n in names:
        if n and shutil.which(n):
            return shutil.which(n)
    if os.environ.get("PIERFLOW_REQUIRE_BROWSER") == "1":
        pytest.fail("PIERFLOW_REQUIRE_BROWSER=1 but no chromium binary was found (apt-get install chromium)")
    pytest.skip("headless Chromium not installed (apt-get install chromium); set PIERFLOW_REQUIRE_BROWSER=1 to fail")


class TwoCandidates(GoToGoal):
    """Go-to-goal plus a second, rejected candidate swerving left (exercises both colours)."""

    def plan(self, view):
        p = super().plan(view)
        alt = p.chunk.copy()
        alt[:, 1] += 0.6
        return Plan(chunk=p.chunk, t=p.t, info={"candidates": np.stack([p.chunk, alt]), "chosen": 0})


def _screenshot(browser, url, png):
    with tempfile.TemporaryDirectory() as profile:
        cmd = ["timeout", "60", browser, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
               "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
               f"--user-data-dir={profile}", f"--screenshot={png}", "--window-size=800,600",
               "--virtual-time-budget=5000", url]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=90)
    assert proc.returncode == 0, f"chromium failed ({proc.returncode}): {proc.stderr[-800:]}"


def test_exported_scene_renders_in_headless_chromium(tmp_path):
    browser = _chromium()
    sc = scenario("multi-dynamic")
    r = deploy(sc, TwoCandidates(), latency=Constant(5.0), keep_plans=True)
    page = scene.write_html(r, sc, tmp_path / "scene.html")
    html = page.read_text()
    assert page.stat().st_size < 2_000_000
    assert "MeshCat.Viewer" in html and "set_animation" not in html[:200]
    png = tmp_path / "shot.png"
    _screenshot(browser, page.resolve().as_uri(), png)
    # the reference: an empty meshcat viewer (sky gradient and grid), exported the same way
    with scene.visualizer() as vis:
        empty = tmp_path / "empty.html"
        empty.write_text(vis.static_html())
    _screenshot(browser, empty.resolve().as_uri(), tmp_path / "empty.png")
    from PIL import Image
    img = np.asarray(Image.open(png).convert("RGB")).astype(float)
    ref = np.asarray(Image.open(tmp_path / "empty.png").convert("RGB")).astype(float)
    assert img.shape[:2] == (600, 800)
    assert img.std() > 10.0, "the page rendered blank (uniform)"
    changed = (np.abs(img - ref).max(axis=-1) > 40).sum()
    assert changed > 5000, f"the scene looks like an empty viewer ({changed} pixels differ)"
    # the obstacles are red cylinders: the empty viewer has (almost) no red pixels
    red = lambda a: ((a[..., 0] > 150) & (a[..., 1] < 90) & (a[..., 2] < 90)).sum()  # noqa: E731
    assert red(img) > 500 > red(ref), f"no obstacles visible ({red(img)} red pixels)"


def test_scene_server_subprocess_is_ended():
    with scene.visualizer() as vis:
        proc = vis.window.server_proc
        assert proc.poll() is None
    assert proc.poll() is not None
