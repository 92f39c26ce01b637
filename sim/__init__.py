"""The simulated dual-arm cell (installed as `workpiece_grasp_sim`): PyBullet world, robot,
suction cup, eye-in-hand camera and stripe projector, workpieces and the sim node."""
