# The carry arm as the product sees it (a real cell puts its own numbers here). The simulated
# cell's sim/assets/cell.yaml must agree; test/test_sim_cell.py checks that it does.
capture_node:
  ros__parameters:
    joint_prefix: "carry_"
    arm_base_xyz: [0.0, 0.32, 0.0]
    arm_base_yaw: 0.0
    calibration_file: ""
    image_timeout: 10.0
    world_frame: "world"
