# Geometry of the simulated dual-arm cell. World frame: z up, origin on the table top between
# the two arm bases, x away from the robot bench. SI units (metres, radians, kilograms).
world:
  table: {centre: [0.55, 0.0], size: [0.9, 1.4], thickness: 0.04}   # top surface at z = 0
  bench: {centre: [-0.05, 0.0], size: [0.3, 1.1], height: 0.0}      # arms mounted at z = 0
  jig: {position: [0.35, -0.20, 0.0], yaw: 0.0, size: [0.30, 0.24, 0.02]}
carry_arm:
  base: {position: [0.0, 0.32, 0.0], yaw: 0.0}
  home: [0.0, -1.9, 1.9, -1.571, -1.571, 0.0]
  suction_cup:
    length: 0.13           # tool0 to the cup's lip along tool0 z
    inner_radius: 0.015
    outer_radius: 0.020
  camera:                  # optical frame (REP 103) in tool0: position and rpy (small mount error)
    position: [-0.05, 0.0015, 0.11]
    rpy: [0.012, -0.019, 0.007]
    width: 1280
    height: 1024
    fx: 1400.0
    fy: 1400.0
    # Lens distortion (plumb_bob k1, k2, p1, p2, k3) applied to the rendered image.
    distortion: [0.035, -0.02, 0.0004, -0.0003, 0.0]
    near: 0.05
    far: 3.0
  projector:               # projector frame in the camera optical frame: origin at the fan's centre
    baseline: 0.10         # along camera x
    converge_distance: 0.40   # the projector axis crosses the camera axis at this depth
    planes: 9
    spacing_deg: 4.6       # between adjacent light planes
    stripe_sigma_rad: 0.0011   # angular 1-sigma of a light sheet's cross-profile
    colour: [1.0, 0.12, 0.10]
    power: 1.0
welding_arm:
  base: {position: [0.0, -0.32, 0.0], yaw: 0.0}
  home: [0.0, -1.9, 1.9, -1.571, -1.571, 0.0]
  torch: {length: 0.16, tilt: 0.5}
