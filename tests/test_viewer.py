"""The browser viewer (served by viser, driven in Debian's headless Chromium) and the PNG contact sheet."""

import io
import os
import shutil
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from test_cli_errors import ROOT, run_cli
from test_train import make_cache

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    path = tmp_path_factory.mktemp("view") / "c.h5"
    make_cache(path, n_random=12, n_keys=3)
    return path


def _start_viewer(cache_path):
    env = dict(os.environ, PYTHONPATH=ROOT, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "pipeline", "view", "--cache", str(cache_path), "--port", "0"],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.time() + 120
    while time.time() < deadline:
        line = proc.stdout.readline()
        if "http://" in line:
            return proc, line.split("http://", 1)[1].split()[0]
        if proc.poll() is not None:
            break
    proc.kill()
    raise AssertionError("the viewer did not print its URL")


def _canvas_png(page):
    from PIL import Image

    data = page.locator("canvas").first.screenshot()
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB")).astype(np.int16)


ON_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")


@pytest.mark.integration
@pytest.mark.skipif(CHROMIUM is None and not ON_CI,
                    reason="needs Debian's chromium (make test installs it where apt-get can)")
def test_viewer_page_slider_changes_the_mesh(cache, tmp_path):
    from playwright.sync_api import sync_playwright

    if CHROMIUM is None:  # on CI a missing browser is a broken set-up, not a reason to skip the only browser test
        pytest.fail("CI=true but no chromium on PATH: the browser test cannot run (make test installs it with apt-get)")

    proc, address = _start_viewer(cache)
    try:
        import urllib.request

        html = urllib.request.urlopen(f"http://{address}", timeout=30).read().decode()
        assert "<html" in html.lower()
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                        args=["--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
                                              "--use-angle=swiftshader", "--disable-background-networking",
                                              "--disable-component-update", "--disable-sync", "--no-first-run"])
            page = browser.new_page(viewport={"width": 1100, "height": 800})
            page.goto(f"http://{address}", wait_until="load")
            page.wait_for_selector("canvas", timeout=60_000)
            page.get_by_text("pose 0").first.wait_for(timeout=60_000)  # the status panel shows pose 0
            time.sleep(3.0)
            first = _canvas_png(page)
            page.screenshot(path=str(tmp_path / "viewer_pose0.png"))
            slider = page.get_by_role("slider").first
            slider.focus()
            for _ in range(5):
                page.keyboard.press("ArrowRight")
            page.get_by_text("pose 5").first.wait_for(timeout=60_000)
            time.sleep(3.0)
            second = _canvas_png(page)
            page.screenshot(path=str(tmp_path / "viewer_pose5.png"))
            browser.close()
        assert first.shape == second.shape and first.std() > 5  # something is drawn
        changed = np.abs(first - second).max(axis=2) > 30
        assert changed.mean() > 0.002, "the garment did not change between pose 0 and pose 5"
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_contact_sheet(cache, tmp_path):
    from PIL import Image

    out = tmp_path / "sheet.png"
    r = run_cli("render", "--cache", str(cache), "--poses", "0,3,5", "--cols", "2", "--out", str(out))
    assert r.returncode == 0, r.stderr
    img = np.asarray(Image.open(out).convert("RGB")).astype(int)
    assert img.shape[:2] == (800, 600)  # 2 x 2 tiles of 3 x 4 inches at 100 dpi
    blue = (img[..., 2] > img[..., 0] + 40) & (img[..., 2] > 120)  # the garment's flat blue
    assert blue.sum() > 2000
    # each of the three tiles has garment pixels, the empty fourth has none
    h, w = img.shape[0] // 2, img.shape[1] // 2
    tiles = [blue[:h, :w], blue[:h, w:], blue[h:, :w], blue[h:, w:]]
    assert all(t.sum() > 300 for t in tiles[:3]) and tiles[3].sum() == 0
    r = run_cli("render", "--cache", str(cache), "--poses", "0,1", "--color", "delta", "--out", str(tmp_path / "d.png"))
    assert r.returncode == 0, r.stderr


def test_bad_cache_inputs(tmp_path, cache):
    r = run_cli("render", "--cache", str(tmp_path / "none.h5"), "--out", str(tmp_path / "x.png"))
    assert r.returncode == 2 and "none.h5: cache file not found" in r.stderr
    old = tmp_path / "old.h5"
    shutil.copy(cache, old)
    with h5py.File(old, "a") as f:
        f.attrs["schema_version"] = 0
    for cmd in ("render", "view"):
        r = run_cli(cmd, "--cache", str(old), "--port", "0") if cmd == "view" else run_cli(cmd, "--cache", str(old))
        assert r.returncode == 2 and "schema version 0" in r.stderr
    r = run_cli("render", "--cache", str(cache), "--poses", "0,99")
    assert r.returncode == 2 and "out of range" in r.stderr
    assert not (tmp_path / "x.png").exists()
