"""The carry arm's suction cup in the simulated cell: a seal model and a force-limited hold.

Seal: points on the cup's outer rim and inner lip are ray-cast along the cup axis onto what
lies in front of the lip (``rayTestBatch``). The cup seals only if every ray meets the same
workpiece within the bellows' ``compliance`` (+- m from the lip's rest plane), every hit lies
on the sheet of one flat face of it (not in a hole, not on the bend, not past an edge onto the
table), and no hole or edge reaches under the cup's footprint between the rays (the face's
exact polygons say so; the dynamic collision shape has no holes). When it does not seal, the
reason says which point failed and why.

Hold: vacuum ``pressure`` (Pa) times the inner area gives the holding force. A sealed part is
attached to the lip by a fixed constraint whose ``maxForce`` is that force; each physics step
the constraint's wrench at the lip is read back and the seal is lost when the lip would
peel (pull plus tilting moment over the rim radius exceeds the holding force), when it slips
(shear beyond friction times the remaining pressing force) or when the part has moved off the
cup by more than the compliance. A lost part is released and falls.

Frames: the lip frame (``cup_lip``) has z along the cup axis, out of the cup; SI units.
"""
from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np
import pybullet as p

from workpiece_grasp.core.geometry import invert_transform, make_transform, quat_from_matrix

from . import workpieces as wpl

__all__ = ['SuctionCup', 'SuctionState', 'SealCheck']

# Constraint error correction per step: the default 0.2 lets a part lag a moving cup by about
# four steps' travel (1.7 mm at 0.1 m/s), which the compliance check would take for a loss.
_CONSTRAINT_ERP = 0.8
_FACE_TOLERANCE = 5e-4     # m: how far off a face's top plane a ray hit may lie
_LOOK_BEHIND = 0.03        # m: rays start this far behind the lip (inside the cup)


@dataclass
class SealCheck:
    """What a seal test found: ``ok``; ``reason`` (why not, or where it seals); ``body`` the
    workpiece (or None); ``face`` its face index; ``gaps`` (N,) m from the lip's rest plane to
    the surface along the cup axis (positive: the surface lies beyond the lip; NaN: no hit)."""

    ok: bool
    reason: str
    body: Optional[int] = None
    face: Optional[int] = None
    gaps: Optional[np.ndarray] = None


@dataclass
class SuctionState:
    """The cup now: ``enabled`` (vacuum on), ``sealed`` (vacuum reached: a part is held),
    ``holding`` (its body id or None), ``reason`` (the current state, in words: why there is
    no seal, or where it sealed), ``sealed_at`` and ``lost_at`` (sim time, s, of the last
    seal and the last loss, or None) and ``lost_reason`` (why that loss happened)."""

    enabled: bool = False
    sealed: bool = False
    holding: Optional[int] = None
    reason: str = 'vacuum off'
    sealed_at: Optional[float] = None
    lost_at: Optional[float] = None
    lost_reason: str = ''


def _inside(ring, xy) -> bool:
    return cv2.pointPolygonTest(np.asarray(ring, np.float32).reshape(-1, 1, 2),
                                (float(xy[0]), float(xy[1])), False) >= 0


class SuctionCup:
    """The cup on ``arm``'s ``link`` of a ``SimCell``: radii (m), vacuum ``pressure`` (Pa),
    bellows ``compliance`` (+- m), lip ``friction`` coefficient and ``rays`` per ring.
    Radii default to the cell's (``cell.yaml``). Call ``update`` after every physics step."""

    def __init__(self, sim_cell, inner_radius=None, outer_radius=None, pressure=60e3,
                 compliance=0.003, friction=0.5, rays=24, arm='carry_arm', link='cup_lip'):
        cup = sim_cell.cell.cfg['carry_arm']['suction_cup']
        self.inner_radius = float(cup['inner_radius'] if inner_radius is None else inner_radius)
        self.outer_radius = float(cup['outer_radius'] if outer_radius is None else outer_radius)
        if not 0 < self.inner_radius < self.outer_radius:
            raise ValueError('radii must satisfy 0 < inner_radius < outer_radius')
        if not (pressure > 0 and compliance > 0 and friction >= 0 and int(rays) >= 3):
            raise ValueError('pressure and compliance must be positive, friction >= 0, '
                             'rays >= 3')
        self.sim = sim_cell
        self.client = sim_cell.cell.client
        self.arm, self.link = arm, link
        body = sim_cell.cell.arms[arm]
        links = {p.getJointInfo(body, j, physicsClientId=self.client)[12].decode(): j
                 for j in range(p.getNumJoints(body, physicsClientId=self.client))}
        if link not in links:
            raise ValueError(f'{arm} has no link {link!r}')
        self._link_index = links[link]
        self.pressure, self.compliance, self.friction = float(pressure), float(compliance), \
            float(friction)
        angles = np.linspace(0.0, 2 * np.pi, int(rays), endpoint=False)
        ring = np.column_stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)])
        self._rim = np.vstack([self.outer_radius * ring, self.inner_radius * ring])  # lip frame
        self._angles = np.degrees(np.r_[angles, angles])
        self._ring_names = ['outer rim'] * len(angles) + ['inner lip'] * len(angles)
        self.state = SuctionState()
        self.time = 0.0
        self._constraint = None
        self._T_lip_part = None
        self._rearm = True
        p.setPhysicsEngineParameter(erp=_CONSTRAINT_ERP, physicsClientId=self.client)

    # --- the seal -------------------------------------------------------------------------
    @property
    def holding_force(self) -> float:
        """Vacuum force (N): pressure times the area inside the inner lip."""
        return self.pressure * np.pi * self.inner_radius ** 2

    def lip_pose(self) -> np.ndarray:
        """T_world_lip (4 x 4) of the cup now."""
        return self.sim.cell.link_pose(self.arm, self.link)

    def seal_check(self, T_world_lip) -> tuple:
        """(ok, reason): would the cup seal with its lip at ``T_world_lip`` (4 x 4)? Ray casts
        only; no stepping, nothing attached."""
        check = self.inspect(T_world_lip)
        return check.ok, check.reason

    def _point_name(self, k) -> str:
        return f'{self._ring_names[k]} point at {self._angles[k]:.0f} deg'

    def inspect(self, T_world_lip) -> SealCheck:
        """The full seal test at ``T_world_lip`` (4 x 4) as a SealCheck."""
        T = np.asarray(T_world_lip, dtype=float)
        axis = T[:3, 2]
        rim = T[:3, :3] @ self._rim.T
        rim = rim.T + T[:3, 3]
        reach = self.compliance + 0.002
        # Rays start well behind the lip, so that what rises into the cup (a flange past a
        # bend, a neighbouring part) is seen as too close rather than missed.
        starts, ends = rim - max(reach, _LOOK_BEHIND) * axis, rim + reach * axis
        hits = p.rayTestBatch(starts.tolist(), ends.tolist(), physicsClientId=self.client)
        bodies = np.array([h[0] for h in hits])
        points = np.array([h[3] for h in hits], dtype=float)
        gaps = np.where(bodies >= 0, np.einsum('ij,j->i', points - rim, axis), np.nan)
        parts = {part.body: part for part in self.sim.parts}
        names = {b: n for n, b in self.sim.cell.static_bodies.items()}
        for k, body in enumerate(bodies):
            if body < 0:
                return SealCheck(False, f'{self._point_name(k)} finds no surface within '
                                 f'{reach * 1e3:.0f} mm of the lip (past an edge, or too far '
                                 'or tilted)', gaps=gaps)
            if body not in parts:
                what = names.get(body, f'body {body}')
                return SealCheck(False, f'{self._point_name(k)} lands on the {what}, not on '
                                 'the part (past an edge)', gaps=gaps)
        if len(set(bodies.tolist())) > 1:
            return SealCheck(False, 'the rim spans two parts', gaps=gaps)
        body = int(bodies[0])
        beyond = np.flatnonzero(np.abs(gaps) > self.compliance)
        if beyond.size:
            k = int(beyond[np.argmax(np.abs(gaps[beyond]))])
            return SealCheck(False, f'{self._point_name(k)} is {gaps[k] * 1e3:+.1f} mm from the '
                             f'lip, beyond the +-{self.compliance * 1e3:.1f} mm compliance '
                             f'(tilted, off the surface, or something in the way)', body,
                             gaps=gaps)
        return self._on_sheet(parts[body], points, T, gaps)

    def _on_sheet(self, placed, points, T_world_lip, gaps) -> SealCheck:
        """Where the hits lie on the part: one face, on its sheet, no edge under the cup."""
        part = placed.part
        T_world_part = wpl.part_pose(self.client, placed.body)
        faces = []
        local = []
        for T_part_face in (f.T_part_face for f in part.faces):
            T_face_world = invert_transform(T_world_part @ T_part_face)
            local.append(points @ T_face_world[:3, :3].T + T_face_world[:3, 3])
        local = np.array(local)                                  # (F, N, 3)
        for k in range(len(points)):
            on = [f for f in range(len(part.faces))
                  if abs(local[f, k, 2]) < _FACE_TOLERANCE
                  and _inside(part.faces[f].outline, local[f, k, :2])]
            if not on:
                return SealCheck(False, f'{self._point_name(k)} is not on a flat face (on the '
                                 'bend or a side wall)', placed.body, gaps=gaps)
            faces.append(on[0])
        if len(set(faces)) > 1:
            return SealCheck(False, f'the rim spans faces {sorted(set(faces))} (across the '
                             'bend)', placed.body, gaps=gaps)
        f = faces[0]
        xy = local[f, :, :2]
        off = np.flatnonzero(~wpl.on_material(part, f, xy))
        if off.size:
            return SealCheck(False, f'{self._point_name(int(off[0]))} falls into a hole',
                             placed.body, f, gaps)
        # Between the rays: the cup's axis meets the face here; no edge or hole may come
        # within the outer radius of it (a hole under the lip or inside the cup leaks).
        T_face_world = invert_transform(T_world_part @ part.faces[f].T_part_face)
        o = T_face_world[:3, :3] @ T_world_lip[:3, 3] + T_face_world[:3, 3]
        d = T_face_world[:3, :3] @ T_world_lip[:3, 2]
        centre = (o - o[2] / d[2] * d)[:2] if abs(d[2]) > 1e-6 else o[:2]
        edge = float(wpl.edge_distance(part, f, centre[None])[0])
        if edge < self.outer_radius:
            holes = [h for h in part.faces[f].holes if _inside(h, centre)
                     or np.min(np.linalg.norm(h - centre, axis=1)) < self.outer_radius]
            what = 'a hole' if holes else 'the edge'
            return SealCheck(False, f'{what} comes within {edge * 1e3:.1f} mm of the cup '
                             f'centre, under the {self.outer_radius * 1e3:.0f} mm lip (leak)',
                             placed.body, f, gaps)
        return SealCheck(True, f'seals on {part.name} face {f} (lip gaps '
                         f'{np.min(gaps) * 1e3:+.1f} to {np.max(gaps) * 1e3:+.1f} mm)',
                         placed.body, f, gaps)

    # --- vacuum and hold ------------------------------------------------------------------
    def enable(self) -> None:
        """Switch the vacuum on; the cup seals at the next ``update`` where the seal holds."""
        if not self.state.enabled:
            self.state.enabled = True
            self.state.reason = 'vacuum on, no seal yet'
            self._rearm = True

    def disable(self) -> None:
        """Switch the vacuum off and let go of a held part."""
        self._release()
        self.state.enabled = False
        self.state.sealed = False
        self.state.reason = 'vacuum off'

    def _release(self) -> None:
        if self._constraint is not None:
            p.removeConstraint(self._constraint, physicsClientId=self.client)
        self._constraint = None
        self._T_lip_part = None
        self.state.holding = None

    def _attach(self, body) -> None:
        arm = self.sim.cell.arms[self.arm]
        link = self._link_index
        ls = p.getLinkState(arm, link, computeForwardKinematics=True,
                            physicsClientId=self.client)
        T_world_linkcom = make_transform(np.asarray(ls[1]), ls[0])
        T_world_lip = make_transform(np.asarray(ls[5]), ls[4])
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        T_world_com = make_transform(np.asarray(orn), pos)
        # Both constraint frames at the lip, so that its wrench reads at the lip, lip axes.
        T_parent = invert_transform(T_world_linkcom) @ T_world_lip
        T_child = invert_transform(T_world_com) @ T_world_lip
        cid = p.createConstraint(arm, link, body, -1, p.JOINT_FIXED, [0, 0, 0],
                                 T_parent[:3, 3].tolist(), T_child[:3, 3].tolist(),
                                 quat_from_matrix(T_parent[:3, :3]).tolist(),
                                 quat_from_matrix(T_child[:3, :3]).tolist(),
                                 physicsClientId=self.client)
        p.changeConstraint(cid, maxForce=self.holding_force, physicsClientId=self.client)
        self._constraint = cid
        self._T_lip_part = invert_transform(T_world_lip) @ wpl.part_pose(self.client, body)
        self.state.holding = body

    def _loss(self) -> Optional[str]:
        """Why the held part's seal is lost now, or None while it holds."""
        body = self.state.holding
        T_lip_part = invert_transform(self.lip_pose()) @ wpl.part_pose(self.client, body)
        delta = invert_transform(self._T_lip_part) @ T_lip_part
        shift = float(np.linalg.norm(delta[:3, 3]))
        angle = float(np.arccos(np.clip((np.trace(delta[:3, :3]) - 1) / 2, -1.0, 1.0)))
        if shift + angle * self.outer_radius > self.compliance:
            return (f'the part moved {shift * 1e3:.1f} mm and turned {np.degrees(angle):.1f} '
                    f'deg on the cup, beyond the {self.compliance * 1e3:.1f} mm compliance')
        wrench = np.asarray(p.getConstraintState(self._constraint, physicsClientId=self.client))
        # The wrench on the part in lip axes: -z pulls it towards the cup (the seal's tension).
        pull = -wrench[2]
        shear = float(np.hypot(wrench[0], wrench[1]))
        moment = float(np.hypot(wrench[3], wrench[4]))
        load = pull + moment / self.outer_radius
        if load > self.holding_force:
            return (f'the lip peels: {pull:.1f} N pull + {moment:.2f} N m tilt over the '
                    f'{self.outer_radius * 1e3:.0f} mm rim = {load:.1f} N > '
                    f'{self.holding_force:.1f} N vacuum force')
        grip = self.friction * max(self.holding_force - pull, 0.0)
        if shear > grip:
            return f'the part slips: {shear:.1f} N shear > {grip:.1f} N lip friction'
        return None

    def update(self, sim_time=None) -> Optional[str]:
        """Advance the cup by one physics step (call after ``stepSimulation``); ``sim_time``
        (s) is the sim's clock, default this cup's own count of steps. Returns a line when the
        seal is reached or lost, else None."""
        self.time = self.time + self.sim.cell.time_step if sim_time is None else float(sim_time)
        if not self.state.enabled:
            return None
        if self.state.holding is not None:
            if self.state.holding not in {part.body for part in self.sim.parts}:
                self._constraint = None   # the body was removed, and its constraint with it
                self._T_lip_part = None
                self.state.holding = None
                self.state.sealed = False
                self.state.reason = 'the held part was removed'
                return None
            why = self._loss()
            if why is None:
                return None
            self._release()
            self.state.sealed = False
            self.state.lost_at = self.time
            self.state.lost_reason = why
            self.state.reason = f'seal lost at {self.time:.3f} s: {why}'
            self._rearm = False
            return self.state.reason
        check = self.inspect(self.lip_pose())
        if not check.ok:
            self._rearm = True     # the cup has left the part: it may seal again
            self.state.reason = f'no seal: {check.reason}'
            return None
        if not self._rearm:
            return None
        self._attach(check.body)
        self.state.sealed = True
        self.state.sealed_at = self.time
        self.state.reason = f'vacuum reached at {self.time:.3f} s: {check.reason}'
        return self.state.reason
