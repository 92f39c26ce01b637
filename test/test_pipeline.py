"""The whole chain at topic level with the sim: every node in its own process, from the
`capture` call to `grasp/pose`; and a node killed mid-cycle, restarted, the cycle completing."""
import os
import signal

import numpy as np
import pytest

from workpiece_grasp.conversions import pose_to_matrix
from workpiece_grasp.core.calibration import save_calibration
from workpiece_grasp_sim.dataset import truth_calibration
from workpiece_grasp_sim.demo import node_specs
from workpiece_grasp_sim.scene import SimCell

from node_harness import running_cell

TIMEOUT = 300.0  # s, per stage: the first capture compiles numba kernels; nothing is timed
SEED = 2         # a plate that admits a grasp


@pytest.fixture
def cell(ros_domain, tmp_path):
    sim = SimCell()
    cal = tmp_path / 'cal.yaml'
    save_calibration(truth_calibration(sim), cal)
    sim.new_scene(SEED)
    truth = sim.target_truth()
    sim.close()
    with running_cell(node_specs(SEED, cal, 1280, 1024, match_timeout=TIMEOUT), ros_domain,
                      tmp_path / 'logs', 'pipeline_test', TIMEOUT) as (group, cmd):
        yield group, cmd, truth


def _check_grasp(cmd, stamp, truth):
    got = cmd.wait_for('grasp/pose', stamp, TIMEOUT)
    assert got is not None, 'no grasp/pose for the capture'
    pose = got.msg
    assert pose.header.frame_id == 'world'
    T = pose_to_matrix(pose.pose)
    plane = truth['planes'][0]
    n = np.asarray(plane['normal'])
    # On the target's top face, approaching along its normal.
    assert abs(T[:3, 3] @ n - plane['offset']) < 1e-3
    assert np.degrees(np.arccos(np.clip(T[:3, 2] @ n, -1, 1))) < 1.0
    for topic in ('capture/ambient', 'segmentation/mask', 'workpiece/points'):
        assert cmd.wait_for(topic, stamp, 1.0) is not None, topic


def test_capture_to_grasp_pose(cell):
    group, cmd, truth = cell
    stamp, _, reason = cmd.capture(TIMEOUT)
    assert stamp is not None, reason
    _check_grasp(cmd, stamp, truth)


def test_node_killed_mid_cycle_is_restarted_and_cycle_completes(cell):
    group, cmd, truth = cell
    stamp, _, reason = cmd.capture(TIMEOUT)
    assert stamp is not None, reason
    os.killpg(group.pid('cloud_node'), signal.SIGKILL)  # dies before it can finish the cloud
    assert cmd.spin_until(lambda: group.dead() == ['cloud_node'], TIMEOUT)
    assert group.restart_dead(cmd.node) == ['cloud_node']
    group.wait_until_up(cmd.node, timeout=TIMEOUT, spin=cmd.spin)
    stamp, _, reason = cmd.capture(TIMEOUT)  # the cycle, retried
    assert stamp is not None, reason
    _check_grasp(cmd, stamp, truth)
