"""``preafford bench explore``: the explorer's latencies, through its own controller and app.

No browser: a real :class:`viser.ViserServer` (port 0) receives every scene update, so the
numbers include building and queueing those messages but not the browser's rendering.

* ``click_to_proposals_s`` - a click ray arrives -> the contact point is picked, the m1 P1
  proposals at it are computed and their arrows drawn.
* ``push_round_trip_s`` - Push -> SAPIEN push -> trajectory animation (capped at
  ``explorer.app.MAX_ANIMATION_S``) -> new observation, both heatmaps, grasp proposals and
  c2_hat drawn. The push is ``BENCH_PUSH_LENGTH`` m through the object's centre.

Each is the median of ``repeats`` runs; Undo resets the world between pushes (untimed).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

#: Length (m) of the benchmark push (a typical pre-grasp push).
BENCH_PUSH_LENGTH = 0.10
#: The simulated click comes from this far (m) away, from above and in front.
CLICK_DISTANCE = 1.0
CLICK_DIRECTION = np.array([-0.5, -0.5, 0.7])


def _click_ray(point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    u = CLICK_DIRECTION / np.linalg.norm(CLICK_DIRECTION)
    origin = point + u * CLICK_DISTANCE
    return origin, point - origin


def _push_contact(view) -> tuple[int, tuple[float, float]]:
    """The object point at the trailing side of a push through the centre towards the table
    centre (or +x for an object at the centre), and the push vector."""
    obs = view.obs
    idx = obs.object_indices
    pts = obs.points[idx].astype(np.float64)
    centre = pts.mean(0)
    towards = -centre[:2]
    norm = float(np.linalg.norm(towards))
    u = towards / norm if norm > 1e-3 else np.array([1.0, 0.0])
    rel = pts[:, :2] - centre[:2]
    along, across = rel @ u, np.abs(rel @ np.array([-u[1], u[0]]))
    trailing = along <= np.quantile(along, 0.1)
    k = int(np.flatnonzero(trailing)[np.argmin(across[trailing])])
    return int(idx[k]), (float(u[0] * BENCH_PUSH_LENGTH), float(u[1] * BENCH_PUSH_LENGTH))


def bench_explore(
    model: Path | None = None,
    repeats: int = 5,
    scene: str = "edge",
    category: str = "tablet",
    seed: int = 0,
) -> dict:
    """Median latencies of a click and of a push round trip (see the module docstring)."""
    from explorer.app import ExplorerApp, make_server
    from explorer.controller import Controller
    from explorer.serve import load_policy

    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    policy = load_policy(model)
    clicks: list[float] = []
    pushes: list[float] = []
    with tempfile.TemporaryDirectory(prefix="preafford-bench-") as tmp:
        t0 = time.perf_counter()
        controller = Controller(policy, scene, category, seed, recordings_dir=Path(tmp))
        server = make_server(port=0)
        try:
            app = ExplorerApp(server, controller)
            startup = time.perf_counter() - t0
            view = controller.view()
            obs = view.obs
            targets = obs.object_indices[:: max(1, len(obs.object_indices) // repeats)]
            app.click(*_click_ray(obs.points[targets[0]]))  # warm-up
            for i in targets[:repeats]:
                t = time.perf_counter()
                app.click(*_click_ray(obs.points[i].astype(np.float64)))
                clicks.append(time.perf_counter() - t)
            for _ in range(repeats):
                index, vector = _push_contact(controller.view())
                app.draw(controller.select_index(index))
                app.draw(controller.set_push_vector(*vector))
                t = time.perf_counter()
                result = app.run_push()
                pushes.append(time.perf_counter() - t)
                app.draw(controller.undo())
        finally:
            controller.close()
            server.stop()
    return {
        "scene": scene,
        "category": category,
        "repeats": repeats,
        "model": str(model) if model else "default",
        "click_to_proposals_s": statistics.median(clicks),
        "push_round_trip_s": statistics.median(pushes),
        "push_length_m": BENCH_PUSH_LENGTH,
        "push_moved_m": float(np.hypot(*result.outcome.object_displacement)),
        "startup_s": startup,
        "targets": {"click_to_proposals_s": 0.3, "push_round_trip_s": 2.0},
    }
