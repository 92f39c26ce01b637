# segmentation_node parameters: hand-set from 10-scene comparisons (not yet tuned).
segmentation_node:
  ros__parameters:
    method: rfc
    feature: lab
    lightness_weight: 1.0
    connectivity: 8
    sigma_psi: 0.7
    affinity_threshold: 0.1
    data_weight: 1.0
    k: 2.0
    k_ratio: 0.5
    k_steps: 3
    k_tolerance: 0.002
    seed_core: 0.5
    seed_share: 0.1
    seed_spread: 2.5
    hole_level: 0.3
    shading_scale: 0.0
    smoothing: 0.0
    scale: 2
    band_radius: 3
    histogram_bins: 16
    grabcut_iterations: 5
    max_image_pixels: 16000000
