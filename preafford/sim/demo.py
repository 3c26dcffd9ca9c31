"""A scripted pre-grasp (no learning): push the object towards the nearest feature so
that part of it overhangs or rises, then try grasps along the object's own axes.

It shows what the simulator does with one command, and is the yardstick the learned
policy has to beat on its own.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from preafford.geometry import make_object, make_scene
from preafford.sim.primitives import grasp, place, push
from preafford.sim.sampling import axis_grasps
from preafford.sim.state import Push

#: Share of the object's length the scripted push carries it past the feature's entry line.
PUSH_PAST = {"edge": 0.4, "slot": 0.6, "wall": 0.0, "slope": 0.0}


def scripted_pregrasp(scene_name: str, category: str, seed: int) -> dict:
    scene = make_scene(scene_name, seed)
    obj = make_object(category, seed)
    state = place(scene, obj, seed=seed)
    feature, _, direction = scene.nearest_feature(state.position)
    verts = Rotation.from_quat(np.roll(state.quat, -1)).apply(obj.vertices) + state.position
    along = (verts[:, :2] - np.asarray(feature.entry[:2])) @ np.asarray(feature.approach)
    if feature.kind == "slope":  # stop the trailing end just before the ramp's foot
        length = -float(along.min()) - 0.006
    else:
        length = -float(along.max()) + PUSH_PAST[feature.kind] * float(obj.extents.max())
    length = float(np.clip(length, 0.02, 0.45))
    c = state.position
    action = Push((c[0], c[1], c[2] + obj.extents[2] / 2), tuple(direction * length))

    def best(s) -> dict:
        results = [grasp(scene, obj, s, g) for g in axis_grasps(obj, s)]
        ok = [r for r in results if r.success]
        return {"graspable": bool(ok), "successes": len(ok), "tried": len(results)}

    before = best(state)
    after_state, outcome = push(scene, obj, state, action)
    return {
        "scene": scene_name,
        "object": obj.name,
        "mass_kg": round(obj.mass, 3),
        "feature": feature.name,
        "push": action.to_dict(),
        "push_outcome": {
            "moved_m": [round(v, 4) for v in outcome.object_displacement],
            "rotation_deg": round(float(np.degrees(outcome.rotation)), 1),
            "safe": outcome.safe,
            "fell_off": outcome.flags.fell_off,
            "gripper_collision": outcome.flags.gripper_collision,
        },
        "before_push": before,
        "after_push": best(after_state)
        if outcome.safe
        else {"graspable": False, "reason": "unsafe"},
    }
