# cloud_node: stripe extraction, identification and triangulation (METHOD.md section 2).
# Tuning names match workpiece_grasp.core.stripes.StripeOptions;
# `workpiece-grasp cloud --config config/cloud.yaml` reads the same file. SI units.
cloud_node:
  ros__parameters:
    calibration_file: ''         # calibration YAML (DESIGN.md); required
    intrinsics: 'calibration'    # K and D from 'calibration' (matches the light planes) or 'camera_info'
    match_timeout: 2.0           # s; inputs of one stamp not all here by then: warn and drop
    cache_size: 8                # stamps held at once while waiting for the rest
    bracket_timeout: 1.0         # s; a capture whose short stripe frame came waits this long for its short ambient
    # Raw stripe and its centre
    gamma: 2.2                   # camera encoding gamma (1.0 for a linear sensor)
    min_contrast: 12.0           # linear grey levels
    noise_factor: 4.0            # times the robust noise sigma of the colour feature
    half_window: 3               # px; cross-profile window 2 h + 1
    max_clip: 12                 # px; saturated run the window may widen by, either side
    min_sigma: 0.6               # px; accepted fitted stripe width (1 sigma)
    max_sigma: 4.0               # px
    stripe_sigma: 1.8            # px; stripe width (1 sigma) taken as known where clipped
    # Stripe fitting and noise deletion
    link_px: 1.0                 # px per row; deviation from the segment's prediction
    max_gap: 2                   # rows a segment may skip
    min_length: 12               # rows; shorter segments are noise
    trim: 0                      # rows dropped at each segment end (the window-in-mask check does it)
    mask_dilation: 0             # px the segmentation mask grows by (its edge band is table)
    end_rows: 12                 # rows at each segment end checked for the turn onto a side face
    end_tolerance: 0.0005        # m; an end point this far off the line of the rows inward goes
    # Identification
    working_distance: 0.40       # m; expected depth of the target
    depth_window: 0.065          # m; a segment this far from the reference depth is dropped
