"""From the `capture` call to `workpiece/points` at topic level: sim_node, capture_node and
cloud_node in their own processes; the test stands in for the segmentation with the sim's
true target mask, published on `segmentation/mask` with the capture's stamp, and checks the
cloud against the target's true planes."""
import numpy as np
import pytest

from workpiece_grasp.conversions import cloud_to_numpy, numpy_to_image, pose_to_matrix
from workpiece_grasp.core.calibration import save_calibration
from workpiece_grasp.nodes.common import RELIABLE_QOS
from workpiece_grasp_sim.dataset import ignore_band, truth_calibration
from workpiece_grasp_sim.demo import node_specs
from workpiece_grasp_sim.scene import SimCell

from node_harness import running_cell

TIMEOUT = 120.0  # s, per wait: generous for a loaded 2-core machine; nothing is timed
SEED = 2
NODES = ('sim_node', 'capture_node', 'cloud_node')


@pytest.fixture
def cell(ros_domain, tmp_path):
    # A twin of the sim node's first scene (scenes are seeded): the true mask of the view,
    # as sim-dataset writes it (the target less its one-pixel outline band).
    sim = SimCell()
    cal = tmp_path / 'cal.yaml'
    save_calibration(truth_calibration(sim), cal)
    sim.new_scene(SEED)
    view = sim.capture(np.random.default_rng(0), projector_on=False)
    mask = np.where(ignore_band(view.instance == sim.scene.target.body) == 255, 255,
                    0).astype(np.uint8)
    truth = sim.target_truth()
    sim.close()
    specs = [s for s in node_specs(SEED, cal, 1280, 1024, match_timeout=TIMEOUT)
             if s.name in NODES]
    with running_cell(specs, ros_domain, tmp_path / 'logs', 'capture_to_cloud_test',
                      TIMEOUT) as (_, cmd):
        yield cmd, mask, view.T_world_camera, truth


def test_capture_gives_the_target_cloud_on_its_true_planes(cell):
    from sensor_msgs.msg import Image
    from std_msgs.msg import Header
    cmd, mask, T_twin, truth = cell
    mask_pub = cmd.node.create_publisher(Image, 'segmentation/mask', RELIABLE_QOS)
    assert cmd.spin_until(lambda: mask_pub.get_subscription_count() > 0, TIMEOUT)
    stamp, _, reason = cmd.capture(TIMEOUT)
    assert stamp is not None, reason
    pose = cmd.wait_for('capture/camera_pose', stamp, TIMEOUT)
    assert pose is not None
    # The twin saw the same view, so its mask is the capture's.
    assert np.allclose(pose_to_matrix(pose.msg.pose), T_twin, atol=1e-6)
    header = Header(frame_id='camera_optical_frame')
    header.stamp.sec, header.stamp.nanosec = stamp
    mask_pub.publish(numpy_to_image(mask, 'mono8', header))
    got = cmd.wait_for('workpiece/points', stamp, TIMEOUT)
    assert got is not None, 'no workpiece/points for the capture'
    msg = got.msg
    assert msg.header.frame_id == 'world'
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == stamp
    assert 'stripe' in {f.name for f in msg.fields}
    points, stripe = cloud_to_numpy(msg)
    assert points.shape[0] > 500 and stripe is not None
    assert len(np.unique(stripe)) >= 4 and stripe.min() >= 0
    dist = np.min([np.abs(points @ np.asarray(p['normal']) - p['offset'])
                   for p in truth['planes']], axis=0)
    assert np.mean(dist <= 0.5e-3) >= 0.995, np.percentile(dist, [50, 99, 100])
    assert np.sqrt(np.mean(dist[dist <= 0.5e-3] ** 2)) < 0.2e-3
