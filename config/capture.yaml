# capture_node's exposure bracket (the node's other parameters, the carry arm's, are in
# robot.yaml). Where glare saturates the stripe frame the camera is blind to the stripe: a
# second, shorter-exposed stripe and ambient pair is taken and merged there by cloud_node.
capture_node:
  ros__parameters:
    bracket_share: 0.001            # share of the stripe frame saturated in every channel that calls for the pair (1.0: never)
    short_exposure: 0.25            # the pair's exposure, times the camera's own
    camera_node: "sim_node"         # the camera driver whose parameter service sets the exposure
    exposure_parameter: "exposure_scale"   # its exposure multiplier parameter (1.0: normal)
