"""Foxglove well-known messages (JSON encoding) so Foxglove's 3D panel shows the team moving.

``/tf`` carries one ``foxglove.FrameTransform`` per frame and tick: ``object``, ``<vehicle>/base`` and
``<vehicle>/ee``, all children of ``world``. ``/scene`` carries a ``foxglove.SceneUpdate`` with a sphere (or
box) for the object, a box and four rotor discs per base, a cylinder per arm link, and the environment
(ground, blocks). The world frame is the project's NED frame (x north, y east, z down), so the team hangs
"upside down" in Foxglove's default z-up view; set the 3D panel's up axis or follow a frame.

:class:`TeamScene` holds parameters (the plant's models, its own Pinocchio data buffers); its methods are
functions of a :class:`~qmhil.plant.PlantState`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from qmhil.recording.jsonschema import BOOL, INT, NUM, STR, arr, obj
from qmhil.rotations import quat_to_rot, rot_to_quat

__all__ = [
    "WORLD_FRAME",
    "FRAME_TRANSFORM_SCHEMA",
    "SCENE_UPDATE_SCHEMA",
    "TeamScene",
    "timestamp",
]

WORLD_FRAME = "world"
_BASE_JOINT = 2  # qmhil.model.qm.BASE_JOINT: universe, translation, base rotation
_R_Y90 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # cylinder z axis → link x axis

# ---------------------------------------------------------------------------------------------- schemas
_F = NUM  # nullable: a diverged state is recorded as null, not as invalid JSON
_TIME = obj({"sec": INT | {"minimum": 0}, "nsec": INT | {"minimum": 0, "maximum": 999_999_999}}, title="time")
_DURATION = obj({"sec": INT, "nsec": INT | {"minimum": 0, "maximum": 999_999_999}}, title="duration")
_V3 = obj({"x": _F, "y": _F, "z": _F}, title="foxglove.Vector3")
_Q = obj({"x": _F, "y": _F, "z": _F, "w": _F}, title="foxglove.Quaternion")
_COLOR = obj({"r": _F, "g": _F, "b": _F, "a": _F}, title="foxglove.Color")
_POSE = obj({"position": _V3, "orientation": _Q}, title="foxglove.Pose")
_CUBE = obj({"pose": _POSE, "size": _V3, "color": _COLOR}, title="foxglove.CubePrimitive")
_SPHERE = obj({"pose": _POSE, "size": _V3, "color": _COLOR}, title="foxglove.SpherePrimitive")
_CYLINDER = obj({"pose": _POSE, "size": _V3, "bottom_scale": _F, "top_scale": _F, "color": _COLOR},
                title="foxglove.CylinderPrimitive")
_KV = obj({"key": STR, "value": STR}, title="foxglove.KeyValuePair")

FRAME_TRANSFORM_SCHEMA: dict[str, Any] = obj(
    {"timestamp": _TIME, "parent_frame_id": STR, "child_frame_id": STR, "translation": _V3, "rotation": _Q},
    title="foxglove.FrameTransform", desc="A transform between two named coordinate frames in 3D space",
)
_ENTITY = obj(
    {"timestamp": _TIME, "frame_id": STR, "id": STR, "lifetime": _DURATION, "frame_locked": BOOL,
     "metadata": arr(_KV), "arrows": arr({"type": "object"}), "cubes": arr(_CUBE), "spheres": arr(_SPHERE),
     "cylinders": arr(_CYLINDER), "lines": arr({"type": "object"}), "triangles": arr({"type": "object"}),
     "texts": arr({"type": "object"}), "models": arr({"type": "object"})},
    title="foxglove.SceneEntity",
    required=["timestamp", "frame_id", "id", "lifetime", "frame_locked", "cubes", "spheres", "cylinders"],
)
SCENE_UPDATE_SCHEMA: dict[str, Any] = obj(
    {"deletions": arr(obj({"timestamp": _TIME, "type": INT, "id": STR}, title="foxglove.SceneEntityDeletion")),
     "entities": arr(_ENTITY)},
    title="foxglove.SceneUpdate", desc="An update to the entities displayed in a 3D scene",
)

_OBJECT_RGBA = (0.9, 0.55, 0.1, 0.9)
_BASE_RGBA = (0.2, 0.4, 0.8, 0.8)
_ROTOR_RGBA = (0.1, 0.1, 0.1, 0.5)
_LINK_RGBA = (0.7, 0.7, 0.7, 1.0)
_ENV_RGBA = (0.3, 0.3, 0.3, 0.6)
_GROUND_RGBA = (0.5, 0.6, 0.5, 0.3)


def timestamp(t_ns: int) -> dict[str, int]:
    """Foxglove ``time``: ``{sec, nsec}``."""
    return {"sec": int(t_ns // 1_000_000_000), "nsec": int(t_ns % 1_000_000_000)}


class TeamScene:
    """Builds ``/tf`` and ``/scene`` payloads from plant states. ``plant`` is a :class:`qmhil.plant.Plant`."""

    def __init__(self, plant: Any) -> None:
        sc = plant.sc
        self.names = [v.name for v in sc.vehicles]
        self._vehicles = [(veh.qm, veh.qm.model.createData(), veh.cfg, veh.rotors) for veh in plant.vehicles]
        self._object = sc.object
        self._env = sc.environment

    def transforms(self, ps: Any) -> list[dict[str, Any]]:
        """One ``foxglove.FrameTransform`` per frame (object, each base, each end-effector)."""
        ts = timestamp(ps.t_ns)
        o = ps.object
        out = [_tf(ts, "object", o.p_W, np.asarray(o.q_WO))]
        for name, (p_B, R_B), (p_E, R_E), _ in zip(self.names, *self._kinematics(ps), strict=True):
            out.append(_tf(ts, f"{name}/base", p_B, rot_to_quat(R_B)))
            out.append(_tf(ts, f"{name}/ee", p_E, rot_to_quat(R_E)))
        return out

    def update(self, ps: Any) -> dict[str, Any]:
        """A ``foxglove.SceneUpdate`` replacing every entity (same ids each tick)."""
        ts = timestamp(ps.t_ns)
        o = ps.object
        R_o = quat_to_rot(np.asarray(o.q_WO))
        size = np.asarray(self._object.size_m, float)
        ent_obj = _entity(ts, "object")
        if self._object.shape == "sphere":
            ent_obj["spheres"].append(_prim(o.p_W, R_o, np.full(3, 2 * size[0]), _OBJECT_RGBA))
        else:
            ent_obj["cubes"].append(_prim(o.p_W, R_o, 2 * size, _OBJECT_RGBA))
        entities = [ent_obj]
        bases, ees, links = self._kinematics(ps)
        for k, (name, (p_B, R_B), (_qm, _data, cfg, rotors)) in enumerate(zip(self.names, bases, self._vehicles,
                                                                              strict=True)):
            e = _entity(ts, name)
            L = cfg.rotors.arm_length_m
            e["cubes"].append(_prim(p_B, R_B, np.array([0.8 * L, 0.8 * L, 0.06]), _BASE_RGBA))
            for xy in rotors.positions_B_m:
                p_r = p_B + R_B @ np.array([xy[0], xy[1], -0.04])
                e["cylinders"].append(_prim(p_r, R_B, np.array([0.5 * L, 0.5 * L, 0.01]), _ROTOR_RGBA)
                                      | {"bottom_scale": 1.0, "top_scale": 1.0})
            for (p_c, R_c), link in zip(links[k], cfg.links, strict=True):
                d = 2 * link.radius_m
                e["cylinders"].append(_prim(p_c, R_c, np.array([d, d, link.length_m]), _LINK_RGBA)
                                      | {"bottom_scale": 1.0, "top_scale": 1.0})
            e["metadata"].append({"key": "vehicle", "value": name})
            entities.append(e)
        env = _entity(ts, "environment")
        if self._env.ground:
            env["cubes"].append(_prim(np.array([0.0, 0.0, self._env.ground_z_m + 0.005]), np.eye(3),
                                      np.array([10.0, 10.0, 0.01]), _GROUND_RGBA))
        for b in self._env.blocks:
            env["cubes"].append(_prim(np.asarray(b.center_W_m, float), np.eye(3),
                                      2 * np.asarray(b.half_extents_m, float), _ENV_RGBA))
        entities.append(env)
        return {"deletions": [], "entities": entities}

    def _kinematics(self, ps: Any) -> tuple[list[tuple[Any, Any]], list[tuple[Any, Any]], list[list[Any]]]:
        import pinocchio as pin  # here, so that a recorder that only needs the schemas does not load it

        bases, ees, links = [], [], []
        for (qm, data, cfg, _), vs in zip(self._vehicles, ps.vehicles, strict=True):
            pin.framesForwardKinematics(qm.model, data, vs.q)
            mb = data.oMi[_BASE_JOINT]
            bases.append((np.array(mb.translation), np.array(mb.rotation)))
            me = data.oMf[qm.ee_frame]
            ees.append((np.array(me.translation), np.array(me.rotation)))
            ls = []
            for j, link in enumerate(cfg.links, start=_BASE_JOINT + 1):
                mj = data.oMi[j]
                R = np.array(mj.rotation)
                ls.append((np.array(mj.translation) + R[:, 0] * (link.length_m / 2), R @ _R_Y90))
            links.append(ls)
        return bases, ees, links


# ---------------------------------------------------------------------------------------------- private
def _v3(p: Any) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _q(q_wxyz: Any) -> dict[str, float]:
    return {"x": float(q_wxyz[1]), "y": float(q_wxyz[2]), "z": float(q_wxyz[3]), "w": float(q_wxyz[0])}


def _tf(ts: dict[str, int], child: str, p: Any, q_wxyz: Any) -> dict[str, Any]:
    return {"timestamp": ts, "parent_frame_id": WORLD_FRAME, "child_frame_id": child,
            "translation": _v3(p), "rotation": _q(q_wxyz)}


def _prim(p: Any, R: Any, size: Any, rgba: tuple[float, float, float, float]) -> dict[str, Any]:
    return {"pose": {"position": _v3(p), "orientation": _q(rot_to_quat(np.asarray(R)))}, "size": _v3(size),
            "color": dict(zip("rgba", rgba, strict=True))}


def _entity(ts: dict[str, int], ident: str) -> dict[str, Any]:
    return {"timestamp": ts, "frame_id": WORLD_FRAME, "id": ident, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False, "metadata": [], "arrows": [], "cubes": [], "spheres": [], "cylinders": [],
            "lines": [], "triangles": [], "texts": [], "models": []}
