"""Headless Chromium for the explorer: launch flags, page helpers and pixel reading.

Used by the browser tests (``tests/test_explorer_browser.py``) and by
``python -m explorer.screenshot``. Needs the PyPI ``playwright`` package and a system
Chromium (Debian: ``apt-get install -y chromium``); ``playwright install`` is never used.
WebGL runs on ANGLE's SwiftShader backend (``--use-gl=swiftshader`` would disable it).
"""

from __future__ import annotations

import base64
import shutil
import time
from collections.abc import Callable
from typing import Any

import numpy as np

#: Flags that give headless Chromium a working WebGL 2 without a GPU.
CHROMIUM_ARGS = (
    "--headless",
    "--no-sandbox",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
)
#: Page size of tests and screenshots.
VIEWPORT = {"width": 1280, "height": 800}
#: The 3D canvas (viser also adds a 0x0 overlay canvas).
CANVAS = "canvas[data-engine]"
#: First frames take 3-4 s on SwiftShader; a new node type ~3 s of shader compile.
LOAD_TIMEOUT_S = 60.0

# Copies the WebGL canvas into a 2D canvas and returns [width, height, base64 RGBA].
_READ_CANVAS = """() => {
  const c = document.querySelector('canvas[data-engine]');
  const o = document.createElement('canvas');
  o.width = c.width; o.height = c.height;
  const x = o.getContext('2d');
  x.drawImage(c, 0, 0);
  const d = x.getImageData(0, 0, c.width, c.height).data;
  let s = '';
  for (let i = 0; i < d.length; i += 0x8000) {
    s += String.fromCharCode.apply(null, d.subarray(i, i + 0x8000));
  }
  return [c.width, c.height, btoa(s)];
}"""


def chromium_path() -> str | None:
    """The system Chromium, or None."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


def launch(playwright: Any) -> Any:
    """A headless Chromium browser (raises RuntimeError when none is installed)."""
    exe = chromium_path()
    if exe is None:
        raise RuntimeError("no chromium on PATH: apt-get install -y chromium")
    return playwright.chromium.launch(executable_path=exe, args=list(CHROMIUM_ARGS))


def page_url(port: int) -> str:
    """The explorer URL with a fixed device pixel ratio (stable canvas size) and no logo."""
    return f"http://127.0.0.1:{port}/?fixedDpr=1&hideViserLogo"


def read_canvas(page: Any) -> np.ndarray:
    """What the 3D canvas shows, as an (H, W, 4) uint8 array (viser keeps the buffer)."""
    w, h, data = page.evaluate(_READ_CANVAS)
    return np.frombuffer(base64.b64decode(data), np.uint8).reshape(h, w, 4)


def color_mask(image: np.ndarray, colors: np.ndarray, tolerance: int = 6) -> np.ndarray:
    """(H, W) bool: pixels within ``tolerance`` (per channel) of any of ``colors`` (K, 3)."""
    from scipy.spatial import cKDTree

    rgb = image[..., :3].reshape(-1, 3).astype(np.float64)
    wanted = np.unique(np.asarray(colors, np.float64).reshape(-1, 3), axis=0)
    dist, _ = cKDTree(wanted).query(rgb, p=np.inf, distance_upper_bound=tolerance + 0.5)
    return np.isfinite(dist).reshape(image.shape[:2])


def count_colors(image: np.ndarray, colors: np.ndarray, tolerance: int = 6) -> int:
    """How many pixels of ``image`` are within ``tolerance`` of any of ``colors``."""
    return int(color_mask(image, colors, tolerance).sum())


def wait_until(predicate: Callable[[], Any], timeout: float = LOAD_TIMEOUT_S, every=0.25) -> Any:
    """Poll ``predicate`` until it returns something truthy; TimeoutError after ``timeout``."""
    end = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > end:
            raise TimeoutError(f"condition not met within {timeout:.0f} s")
        time.sleep(every)


def project(camera: Any, point: Any) -> tuple[float, float]:
    """Pixel (x, y) of a world point in a client's view (viser camera: OpenCV
    convention, +z forward, vertical fov, image size in CSS pixels)."""
    from scipy.spatial.transform import Rotation

    w, h = float(camera.image_width), float(camera.image_height)
    qw, qx, qy, qz = (float(v) for v in camera.wxyz)
    rot = Rotation.from_quat([qx, qy, qz, qw]).as_matrix()  # world-from-camera
    local = rot.T @ (np.asarray(point, float) - np.asarray(camera.position, float))
    if local[2] <= 0:
        raise ValueError("the point is behind the camera")
    f = (h / 2) / np.tan(float(camera.fov) / 2)
    return float(w / 2 + f * local[0] / local[2]), float(h / 2 + f * local[1] / local[2])


def nudge(page: Any, at: tuple[float, float] = (60.0, 400.0)) -> None:
    """Move the mouse a little over the canvas: viser renders on demand, and a node whose
    shaders finished compiling after the last frame shows only at the next one."""
    x, y = at
    page.mouse.move(x, y)
    page.mouse.move(x + 5, y + 5)
