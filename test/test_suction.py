"""sim/suction.py: the cup seals only on a flat patch of one part within its compliance, holds
a part with a force-limited constraint, and drops it (reporting when) when the seal fails."""
import numpy as np
import pybullet as p
import pytest

from workpiece_grasp.core.geometry import invert_transform, make_transform
from workpiece_grasp.core.motion import spin_towards
from workpiece_grasp_sim import workpieces as wpl
from workpiece_grasp_sim.scene import SimCell
from workpiece_grasp_sim.suction import SuctionCup

DOWN = np.diag([1.0, -1.0, -1.0])      # lip z (the cup axis) pointing down


@pytest.fixture(scope='module')
def sim():
    s = SimCell(seed=0, width=64, height=48)
    yield s
    s.close()


def _circle(centre, radius, n=48):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([np.cos(a), np.sin(a)]) * radius + centre


def _plate(sim, size=(0.16, 0.12), thickness=0.003, holes=(), at=(0.5, 0.2, 0.3)):
    """A fresh scene with one flat plate resting at ``at`` (x, y, yaw)."""
    sim.clear_parts()
    w, h = size
    part = wpl.plate_from_outline([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2],
                                   [-w / 2, h / 2]], holes=holes, thickness=thickness)
    placed = sim.add_part(part, wpl.resting_transform(part, *at), np.random.default_rng(0))
    sim.cell.step(60)
    return placed


def _lip_on(sim, placed, xy, depth=0.0005, tilt=0.0, face=0):
    """Lip pose on the part's top face at face-local ``xy`` (m), pressed ``depth`` m in,
    tilted ``tilt`` rad about the face's y axis."""
    T_face = wpl.part_pose(sim.cell.client, placed.body) @ placed.part.faces[face].T_part_face
    c, s = np.cos(tilt), np.sin(tilt)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ DOWN
    return T_face @ make_transform(R, [xy[0], xy[1], -depth])


def _put_arm(sim, T_world_lip, seed=None):
    kin = sim.cell.kinematics['carry_arm']
    seed = sim.cell.joints('carry_arm') if seed is None else seed
    # The cup is round: turn it about its axis to suit the wrist.
    T_tool0 = spin_towards(T_world_lip @ invert_transform(sim.cell.tool_frames['cup_lip']),
                           kin.fk(seed)[:3, :3])
    q = kin.ik(T_tool0, seed).q
    sim.cell.set_joints('carry_arm', q)
    return q


def _lift(sim, cup, height=0.10, seconds=1.0):
    """Raise the lip ``height`` m over ``seconds`` (minimum-jerk), stepping physics and the
    cup; returns the largest shift (m) of the part relative to the lip while it was held."""
    kin = sim.cell.kinematics['carry_arm']
    T_tool_lip = sim.cell.tool_frames['cup_lip']
    start = cup.lip_pose()
    q = sim.cell.joints('carry_arm')
    held = cup.state.holding
    rel0 = invert_transform(start) @ wpl.part_pose(sim.cell.client, held) if held else None
    steps = int(round(seconds / sim.cell.time_step))
    worst = 0.0
    for k in range(1, steps + 1):
        u = k / steps
        T = start.copy()
        T[2, 3] += height * u ** 3 * (10 - 15 * u + 6 * u * u)
        q = kin.ik(T @ invert_transform(T_tool_lip), q).q
        sim.cell.set_joints('carry_arm', q)
        sim.cell.step()
        cup.update()
        if held is not None and cup.state.holding == held:
            rel = invert_transform(cup.lip_pose()) @ wpl.part_pose(sim.cell.client, held)
            worst = max(worst, float(np.linalg.norm(rel[:3, 3] - rel0[:3, 3])))
    return worst


def test_seals_on_the_plates_material(sim):
    placed = _plate(sim)
    cup = SuctionCup(sim)
    ok, reason = cup.seal_check(_lip_on(sim, placed, (-0.02, 0.01)))
    assert ok, reason
    assert 'seals' in reason
    check = cup.inspect(_lip_on(sim, placed, (-0.02, 0.01), depth=0.001))
    assert check.ok and check.body == placed.body and check.face == 0
    # All rim points see the surface 1 mm inside the lip's rest plane.
    assert np.allclose(check.gaps, -0.001, atol=2e-4)


def test_refuses_over_a_hole(sim):
    placed = _plate(sim, holes=[_circle((0.03, 0.0), 0.008)])
    cup = SuctionCup(sim)
    ok, reason = cup.seal_check(_lip_on(sim, placed, (0.03 - 0.015, 0.0)))
    assert not ok and 'hole' in reason, reason            # the inner lip falls into it
    ok, reason = cup.seal_check(_lip_on(sim, placed, (0.03, 0.0)))
    assert not ok and 'hole' in reason, reason            # a hole inside the cup leaks
    ok, reason = cup.seal_check(_lip_on(sim, placed, (-0.03, 0.0)))
    assert ok, reason                                     # away from it the cup seals


def test_refuses_past_an_edge(sim):
    placed = _plate(sim)
    cup = SuctionCup(sim)
    ok, reason = cup.seal_check(_lip_on(sim, placed, (0.08 - 0.01, 0.0)))
    assert not ok and 'edge' in reason, reason
    ok, reason = cup.seal_check(_lip_on(sim, placed, (0.08 - 0.021, 0.0)))
    assert ok, reason
    # Three rays (0, 120, 240 degrees) all on the sheet, but the -x edge passes under the
    # lip between two of them: the footprint test finds it.
    few = SuctionCup(sim, rays=3)
    ok, reason = few.seal_check(_lip_on(sim, placed, (-0.08 + 0.015, 0.0)))
    assert not ok and 'the edge comes within 15.0 mm' in reason, reason


def test_refuses_tilt_beyond_the_compliance(sim):
    placed = _plate(sim)
    cup = SuctionCup(sim, compliance=0.003)
    # 20 mm rim: 5 degrees move it 1.7 mm, 12 degrees 4.2 mm.
    ok, reason = cup.seal_check(_lip_on(sim, placed, (-0.02, 0.0), tilt=np.radians(5)))
    assert ok, reason
    ok, reason = cup.seal_check(_lip_on(sim, placed, (-0.02, 0.0), tilt=np.radians(12)))
    assert not ok and 'compliance' in reason, reason
    ok, reason = cup.seal_check(_lip_on(sim, placed, (-0.02, 0.0), depth=-0.005))
    assert not ok and 'compliance' in reason, reason      # 5 mm short of the surface


def test_refuses_on_a_bent_parts_bend(sim):
    sim.clear_parts()
    part = wpl.make_bent(np.random.default_rng(11))
    placed = sim.add_part(part, wpl.resting_transform(part, 0.5, 0.2, 0.0),
                          np.random.default_rng(0))
    sim.cell.step(60)
    # Centre 12 mm before the bend line of flange A (its edge x = 0): a generous compliance,
    # so that it is the bend, not the height of flange B, that the cup refuses.
    cup = SuctionCup(sim, compliance=0.03)
    ok, reason = cup.seal_check(_lip_on(sim, placed, (-0.012, 0.0)))
    assert not ok and 'bend' in reason, reason
    # With the cell's 3 mm, flange B rising into the cup is too close to the lip.
    ok, reason = SuctionCup(sim).seal_check(_lip_on(sim, placed, (-0.012, 0.0)))
    assert not ok and 'compliance' in reason, reason
    ok, reason = SuctionCup(sim).seal_check(_lip_on(sim, placed, (-0.04, 0.0)))
    assert ok, reason                      # flat flange A, away from the bend, seals


def test_seal_check_does_not_step_or_attach(sim):
    placed = _plate(sim)
    cup = SuctionCup(sim)
    before = wpl.part_pose(sim.cell.client, placed.body)
    cup.seal_check(_lip_on(sim, placed, (0.0, 0.0)))
    assert p.getNumConstraints(physicsClientId=sim.cell.client) == 0
    assert np.array_equal(before, wpl.part_pose(sim.cell.client, placed.body))


def test_centred_grasp_lifts_a_plate(sim):
    placed = _plate(sim)
    cup = SuctionCup(sim)
    _put_arm(sim, _lip_on(sim, placed, (0.0, 0.0)), np.asarray(sim.cell.cfg['carry_arm']['home']))
    assert not cup.state.sealed
    sim.cell.step()
    assert cup.update() is None                      # vacuum off: nothing happens
    cup.enable()
    sim.cell.step()
    event = cup.update()
    assert cup.state.sealed and cup.state.holding == placed.body, cup.state.reason
    assert 'vacuum reached' in event and cup.state.sealed_at == pytest.approx(cup.time)
    z0 = wpl.part_pose(sim.cell.client, placed.body)[2, 3]
    worst = _lift(sim, cup, 0.10, 1.0)
    sim.cell.step(60)
    for _ in range(60):
        cup.update()
    assert cup.state.sealed and cup.state.lost_at is None, cup.state.reason
    assert worst < 1e-3, worst
    assert wpl.part_pose(sim.cell.client, placed.body)[2, 3] - z0 == pytest.approx(0.10, abs=1e-3)
    cup.disable()
    assert not cup.state.sealed and cup.state.holding is None
    sim.cell.step(120)
    assert wpl.part_pose(sim.cell.client, placed.body)[2, 3] < z0 + 0.01   # dropped


def test_off_centre_heavy_part_with_low_pressure_drops(sim):
    placed = _plate(sim, size=(0.22, 0.22), thickness=0.003)    # 1.1 kg
    cup = SuctionCup(sim, pressure=20e3)                         # 14 N of vacuum
    assert placed.part.mass > 1.0 and cup.holding_force == pytest.approx(14.14, abs=0.01)
    _put_arm(sim, _lip_on(sim, placed, (0.08, 0.0)), np.asarray(sim.cell.cfg['carry_arm']['home']))
    cup.enable()
    sim.cell.step()
    cup.update()
    assert cup.state.sealed, cup.state.reason
    start = cup.time
    _lift(sim, cup, 0.10, 1.0)
    assert not cup.state.sealed and cup.state.holding is None
    assert cup.state.lost_at is not None and start < cup.state.lost_at < cup.time
    assert 'peels' in cup.state.lost_reason, cup.state.lost_reason
    assert wpl.part_pose(sim.cell.client, placed.body)[2, 3] < 0.01   # back on the table
    # The same grasp at full pressure near the centre holds.
    placed = _plate(sim, size=(0.22, 0.22), thickness=0.003)
    strong = SuctionCup(sim, pressure=60e3)
    _put_arm(sim, _lip_on(sim, placed, (0.02, 0.0)), np.asarray(sim.cell.cfg['carry_arm']['home']))
    strong.enable()
    sim.cell.step()
    strong.update()
    _lift(sim, strong, 0.10, 1.0)
    assert strong.state.sealed and strong.state.lost_at is None, strong.state.reason


def test_bad_parameters_raise(sim):
    for kwargs in ({'inner_radius': 0.02, 'outer_radius': 0.015}, {'pressure': 0.0},
                   {'compliance': -1.0}, {'rays': 2}, {'link': 'no_such_link'}):
        with pytest.raises(ValueError):
            SuctionCup(sim, **kwargs)
