"""Foxglove well-known messages (JSON encoding) so Foxglove's 3D panel shows the team moving.

``/tf`` carries one ``foxglove.FrameTransform`` per frame and tick: ``object``, ``<vehicle>/base`` and
``<vehicle>/ee``, all children of ``world``. ``/scene`` carries a ``foxglove.SceneUpdate`` with a sphere (or
box) for the object, a box and four rotor discs per base, a cylinder per arm link, and the environment
(ground, blocks). The world frame is the project's NED frame (x north, y east, z down), so the team hangs
"upside down" in Foxglove's default z-up view; set the 3D panel's up axis or follow a frame.

:class:`TeamScene` holds parameters (the plant's models, its own Pinocchio data buffers, the primitives' sizes);
its methods are functions of a :class:`~qmhil.plant.PlantState` (it keeps the last state's frames, computed once
for both payloads).
"""

from __future__ import annotations

from dataclasses import dataclass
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
    """Builds ``/tf`` and ``/scene`` payloads from plant states. ``plant`` is a :class:`qmhil.plant.Plant`.

    The kinematics of a state (and the quaternions of its frames) are computed once for both payloads: the
    last state's are kept, so ``transforms(ps)`` then ``update(ps)`` evaluates them once.
    """

    def __init__(self, plant: Any) -> None:
        sc = plant.sc
        self.names = [v.name for v in sc.vehicles]
        self._vehicles = [(veh.qm, veh.qm.model.createData(), veh.cfg, veh.rotors) for veh in plant.vehicles]
        self._object = sc.object
        self._env = sc.environment
        # per vehicle, what does not change from tick to tick: rotor offsets (base frame), primitive sizes
        self._shapes: list[tuple[dict[str, float], list[np.ndarray], dict[str, float], list[dict[str, float]]]] = []
        for _qm, _data, cfg, rotors in self._vehicles:
            L = cfg.rotors.arm_length_m
            self._shapes.append((
                _v3(np.array([0.8 * L, 0.8 * L, 0.06])),
                [np.array([xy[0], xy[1], -0.04]) for xy in rotors.positions_B_m],
                _v3(np.array([0.5 * L, 0.5 * L, 0.01])),
                [_v3(np.array([2 * link.radius_m, 2 * link.radius_m, link.length_m])) for link in cfg.links],
            ))
        self._last: tuple[Any, list[_Frames]] | None = None

    def transforms(self, ps: Any) -> list[dict[str, Any]]:
        """One ``foxglove.FrameTransform`` per frame (object, each base, each end-effector)."""
        ts = timestamp(ps.t_ns)
        o = ps.object
        out = [_tf(ts, "object", _v3(o.p_W), _q(np.asarray(o.q_WO)))]
        for name, fr in zip(self.names, self._frames(ps), strict=True):
            out.append(_tf(ts, f"{name}/base", fr.p_B, fr.q_B))
            out.append(_tf(ts, f"{name}/ee", fr.p_E, fr.q_E))
        return out

    def update(self, ps: Any) -> dict[str, Any]:
        """A ``foxglove.SceneUpdate`` replacing every entity (same ids each tick)."""
        ts = timestamp(ps.t_ns)
        o = ps.object
        R_o = quat_to_rot(np.asarray(o.q_WO))
        size = np.asarray(self._object.size_m, float)
        ent_obj = _entity(ts, "object")
        pose_o = _pose(_v3(o.p_W), _q(rot_to_quat(R_o)))
        if self._object.shape == "sphere":
            ent_obj["spheres"].append(_prim(pose_o, _v3(np.full(3, 2 * size[0])), _OBJECT_RGBA))
        else:
            ent_obj["cubes"].append(_prim(pose_o, _v3(2 * size), _OBJECT_RGBA))
        entities = [ent_obj]
        for name, fr, (base_size, rotor_offsets, rotor_size, link_sizes) in zip(self.names, self._frames(ps),
                                                                                self._shapes, strict=True):
            e = _entity(ts, name)
            e["cubes"].append(_prim(_pose(fr.p_B, fr.q_B), base_size, _BASE_RGBA))
            cylinders = e["cylinders"]
            for off in rotor_offsets:
                cylinders.append(_prim(_pose(_v3(fr.p + fr.R @ off), fr.q_B), rotor_size, _ROTOR_RGBA)
                                 | {"bottom_scale": 1.0, "top_scale": 1.0})
            for pose_c, link_size in zip(fr.links, link_sizes, strict=True):
                cylinders.append(_prim(pose_c, link_size, _LINK_RGBA) | {"bottom_scale": 1.0, "top_scale": 1.0})
            e["metadata"].append({"key": "vehicle", "value": name})
            entities.append(e)
        env = _entity(ts, "environment")
        if self._env.ground:
            ground = _v3(np.array([0.0, 0.0, self._env.ground_z_m + 0.005]))
            env["cubes"].append(_prim(_pose(ground, dict(_Q_IDENTITY)), _v3(np.array([10.0, 10.0, 0.01])),
                                      _GROUND_RGBA))
        for b in self._env.blocks:
            env["cubes"].append(_prim(_pose(_v3(np.asarray(b.center_W_m, float)), dict(_Q_IDENTITY)),
                                      _v3(2 * np.asarray(b.half_extents_m, float)), _ENV_RGBA))
        entities.append(env)
        return {"deletions": [], "entities": entities}

    def _frames(self, ps: Any) -> list[_Frames]:
        """Per vehicle: base and end-effector positions and quaternions, arm link poses (the last state's kept)."""
        last = self._last
        if last is not None and last[0] is ps:
            return last[1]
        import pinocchio as pin  # here, so that a recorder that only needs the schemas does not load it

        frames = []
        for (qm, data, cfg, _), vs in zip(self._vehicles, ps.vehicles, strict=True):
            pin.framesForwardKinematics(qm.model, data, vs.q)
            mb = data.oMi[_BASE_JOINT]
            p_B, R_B = np.array(mb.translation), np.array(mb.rotation)
            me = data.oMf[qm.ee_frame]
            links = []
            for j, link in enumerate(cfg.links, start=_BASE_JOINT + 1):
                mj = data.oMi[j]
                R = np.array(mj.rotation)
                links.append(_pose(_v3(np.array(mj.translation) + R[:, 0] * (link.length_m / 2)),
                                   _q(rot_to_quat(R @ _R_Y90))))
            frames.append(_Frames(p_B, R_B, _v3(p_B), _q(rot_to_quat(R_B)), _v3(np.array(me.translation)),
                                  _q(rot_to_quat(np.array(me.rotation))), links))
        self._last = (ps, frames)
        return frames


@dataclass(frozen=True)
class _Frames:
    """One vehicle's frames at a state, as Foxglove values (and the base pose as arrays, for the rotors)."""

    p: np.ndarray
    R: np.ndarray
    p_B: dict[str, float]
    q_B: dict[str, float]
    p_E: dict[str, float]
    q_E: dict[str, float]
    links: list[dict[str, Any]]
    """Each arm link's cylinder pose."""


# ---------------------------------------------------------------------------------------------- private
def _v3(p: Any) -> dict[str, float]:
    x, y, z = p.tolist() if isinstance(p, np.ndarray) else p[:3]
    return {"x": float(x), "y": float(y), "z": float(z)}


def _q(q_wxyz: Any) -> dict[str, float]:
    w, x, y, z = q_wxyz.tolist() if isinstance(q_wxyz, np.ndarray) else q_wxyz[:4]
    return {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}


_Q_IDENTITY = _q(rot_to_quat(np.eye(3)))


def _tf(ts: dict[str, int], child: str, p: dict[str, float], q: dict[str, float]) -> dict[str, Any]:
    return {"timestamp": ts, "parent_frame_id": WORLD_FRAME, "child_frame_id": child, "translation": p,
            "rotation": q}


def _pose(p: dict[str, float], q: dict[str, float]) -> dict[str, Any]:
    return {"position": p, "orientation": q}


def _prim(pose: dict[str, Any], size: dict[str, float], rgba: tuple[float, float, float, float]) -> dict[str, Any]:
    return {"pose": pose, "size": dict(size), "color": dict(zip("rgba", rgba, strict=True))}


def _entity(ts: dict[str, int], ident: str) -> dict[str, Any]:
    return {"timestamp": ts, "frame_id": WORLD_FRAME, "id": ident, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False, "metadata": [], "arrows": [], "cubes": [], "spheres": [], "cylinders": [],
            "lines": [], "triangles": [], "texts": [], "models": []}
