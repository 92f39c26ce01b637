"""The product's view of the cell (config/cell.yaml, config/robot.yaml) agrees with the
simulated cell (sim/assets/cell.yaml), and the pick planner works on that geometry."""
from pathlib import Path

import numpy as np
import pytest
import yaml

from workpiece_grasp.core.geometry import make_transform
from workpiece_grasp.orchestration.pick import (CellGeometry, placement_transform, plan_pick,
                                                plan_weld)
from workpiece_grasp_sim.robot_model import carry_tool_transforms, load_cell_config

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='module')
def geom():
    return CellGeometry.load(ROOT / 'config' / 'cell.yaml')


def test_cell_config_matches_sim():
    cell = yaml.safe_load((ROOT / 'config' / 'cell.yaml').read_text())
    sim = load_cell_config()
    for arm in ('carry_arm', 'welding_arm'):
        assert cell[arm]['base'] == sim[arm]['base']
        assert cell[arm]['home'] == sim[arm]['home']
    assert cell['jig']['position'] == sim['world']['jig']['position']
    assert cell['jig']['size'] == sim['world']['jig']['size']
    cup = sim['carry_arm']['suction_cup']
    assert cell['carry_arm']['cup_length'] == cup['length']
    assert cell['carry_arm']['cup_inner_radius'] == cup['inner_radius']
    assert cell['carry_arm']['cup_outer_radius'] == cup['outer_radius']
    assert cell['welding_arm']['torch'] == sim['welding_arm']['torch']
    robot = yaml.safe_load((ROOT / 'config' / 'robot.yaml').read_text())
    params = robot['capture_node']['ros__parameters']
    assert params['arm_base_xyz'] == sim['carry_arm']['base']['position']


def test_geometry_tools_match_sim_urdf(geom):
    frames = carry_tool_transforms(load_cell_config())
    assert np.allclose(geom.T_tool0_lip, frames['cup_lip'])


def test_placement_turns_about_vertical_onto_jig(geom):
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # x along world y
    T_grasp = make_transform(R, [0.5, 0.2, 0.002])
    T = placement_transform(geom, T_grasp)
    placed = T @ T_grasp
    jig = geom.cfg['jig']
    assert np.allclose(placed[:2, 3], jig['position'][:2])
    assert placed[2, 3] == pytest.approx(0.002 + jig['size'][2])
    assert abs(placed[:3, 0] @ [1.0, 0.0, 0.0]) == pytest.approx(1.0)  # along the jig's x
    assert np.allclose(placed[:3, 2], [0, 0, 1])                    # still the same way up


def test_plan_pick_and_weld_reach_their_targets(geom):
    R = np.eye(3)
    T_grasp = make_transform(R, [0.5, 0.2, 0.0015])
    xs, ys = np.meshgrid(np.linspace(-0.05, 0.05, 11), np.linspace(-0.04, 0.04, 9))
    plane = np.column_stack([xs.ravel() + 0.5, ys.ravel() + 0.2, np.full(xs.size, 0.0015)])
    q_view = geom.carry.ik(make_transform(np.diag([1.0, -1.0, -1.0]), [0.5, 0.2, 0.45]),
                           geom.home['carry_arm']).q
    plan = plan_pick(geom, q_view, T_grasp, plane)
    lip_at_grasp = geom.carry.fk(plan.approach.positions[-1]) @ geom.T_tool0_lip
    assert np.allclose(lip_at_grasp[:3, 3], T_grasp[:3, 3], atol=1e-4)
    assert np.allclose(lip_at_grasp[:3, 2], -T_grasp[:3, 2], atol=1e-4)
    lip_at_place = geom.carry.fk(plan.transfer.positions[-1]) @ geom.T_tool0_lip
    expected = (plan.T_shift @ T_grasp)[:3, 3] + [0, 0, geom.cfg['motion']['place_clearance']]
    assert np.allclose(lip_at_place[:3, 3], expected, atol=1e-4)
    # The plane lies centred on the jig.
    centre = (plan.T_shift @ np.r_[plane.mean(axis=0), 1.0])[:2]
    assert np.allclose(centre, geom.cfg['jig']['position'][:2], atol=1e-9)
    assert np.allclose(plan.retreat.positions[-1], geom.home['carry_arm'], atol=1e-3)
    weld = plan_weld(geom, geom.home['welding_arm'], plan.seam)
    assert weld.duration > 0 and np.allclose(weld.positions[-1], geom.home['welding_arm'],
                                             atol=1e-3)
