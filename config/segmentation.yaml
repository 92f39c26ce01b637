# segmentation_node parameters. Hand-set from a first 8-scene comparison (not yet tuned:
# run workpiece-grasp segment DIR --out OUT --tune to write tuned values here).
segmentation_node:
  ros__parameters:
    method: rfc
    feature: lab
    lightness_weight: 1.0
    connectivity: 8
    sigma_psi: 0.5
    affinity_threshold: 0.1
    data_weight: 1.0
    k: 2.0
    k_ratio: 0.5
    k_steps: 4
    k_tolerance: 0.002
    seed_core: 0.5
    seed_spread: 2.5
    background_seed_margin: 2.0
    histogram_bins: 16
    grabcut_iterations: 5
    max_image_pixels: 16000000
