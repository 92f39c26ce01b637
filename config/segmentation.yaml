# Tuned: workpiece-grasp segment --tune (coordinate search, one pass) on the 25 odd scenes of
# sim-dataset --count 50 --seed 1; then enclosed_weight 1.0 and hole_level 0.2, chosen by the
# mean error on all 50 scenes and checked on 20 held-out scenes (--seed 1000). The rim check
# (rim_level 4, rim_width 7, rim_share 0.5) chosen the same way, on the 50 scenes' masks; then
# scale 3 with band_radius 4 (was 2 and 3): 8.62 -> 8.19 % on the 50, 16.2 -> 11.9 % held out.
# hole_arc 120 (round holes whose rim shows on one side only): 7.09 -> 6.32 % on the 50,
# 11.87 -> 10.91 % held out (circles only: 6.34 / 10.96; 200 deg: 6.48 / 11.16; 90: 6.40 /
# 10.97).
# hole_share 0.1 and hole_margin 9.0 (hole seeds only in small regions or near the polygon's
# edge, so a face cut off by a bend or a shadow is no hole): 6.32 -> 4.77 % on the 50, 10.91 ->
# 8.18 % held out (hole_share 0.05 the same, 0.02 and 0.2 worse; hole_margin 6 to 30 the same
# on the sim; 9 is what the textured-table tests need).
# hole_cover 0.6 (a slot whose rim shows on three sides: the rim piece's convex hull is
# dropped): 4.77 -> 4.72 % on the 50 (scenes 8, 11, 46 better, none worse), 8.18 % held out
# unchanged, 4.05 -> 4.02 % on 10 more (0.45 the same; 0.65 and 0.7 keep fewer: 4.74, 4.05).
# seed_rim_depth 0.25 (no object seeds inside the hull of a rim piece turning through 180 deg
# that lies this deep inside the polygon: a bay's or a hole's rim): 4.72 -> 4.23 % on the 50,
# 8.18 -> 8.14 % held out, 4.02 % on 10 more (unchanged); turning through 210 deg instead:
# 4.56 / 8.14 / 4.02 %; no depth test (outline pieces too): 4.21 / 8.14 / 4.02 % but a
# part's face unseeded (16: 10.6 -> 26.9 %, cell scene 1191: 5.0 -> 32.6 %).
# seed_rim_depth 0.2 gives the same, 0.33 8.22 % held out (1018).
# hole_step 10 with hole_step_share 0.07 (a region of the mask ringed all round by lightness
# steps, not lines, smaller than 7 % of the mask, is a hole): 4.23 -> 3.96 % on the 50,
# 8.14 -> 7.79 % held out, 4.02 -> 3.66 % on 10 more (1016 1.68 -> 1.90 %, none worse by
# more); a first version (no one-pixel growth of the steps, 3 px from the outline) gave
# hole_step 8: 4.01 / 7.85 / 3.72, 10: 4.00 / 7.78 / 3.72, 12: 4.00 / 7.78 / 3.72 %;
# hole_step_share 0.05: 4.16 % on the 50 (36's hole kept), 0.1: 8.37 % held out (1015's
# sharp shadow patch dropped).
# face_level 8 with face_hull 0.9 (a part of the polygon off the mask that the outline, its
# straight lines carried on over their gaps, encloses, with no rim line between it and the
# mask, mostly outside the mask's hull, is a face lost in a cast shadow): 3.96 -> 2.14 % on
# the 50, 7.79 -> 6.19 % held out, 3.66 -> 1.66 % on 10 more; face_level 6.5: 2.06 % on the 50
# but with face_hull 1.0 (no hull test) bays came in (41, 1012); 0.9 keeps them out.
# face_contrast 2.0 (a face in the hull taken all the same when it is not the table across its
# carried-on outline): 2.14 -> 1.95 % on the 50 (16), held out the same; 1.5 the same, 3: 1.99.
# Later rules took 16's patch before this one; the contrast then took only 1012's bay
# (0.13 -> 11.15 %): face_contrast 0.0 gives the 50 the same, 7.834 -> 7.283 % held out, 10
# more the same.
# patch_straight 0.8 with patch_thin 8 (a hole of the mask that no rim line borders is a patch
# of light or shadow on the part when straight pieces make its outline, or a sliver at most
# 16 px wide and under 0.75 of its hull): 1.590 -> 1.538 % on the 50 (36: 3.26 -> 0.62 %), held
# out 4.848 -> 4.708 % (1014 3.86 -> 1.84, 1016 1.04 -> 0.27), 10 more the same; patch_thin 10
# and patch_straight 0.6, 0.7 the same; straight pieces 0.89 of 36's patch, at most 0.58 of the rimless holes'.
# hole_tint 2.5 with face_tint 0.35 (on the polygon's box at half size, a*, b* blurred 1.5 px and
# placed between the mask's median tint, 0, and the surroundings', 1, where the mask's spread of
# that position is at most 0.3: a convex region of the mask above 0.5, mean at least 0.8 and 2.5
# spreads above the mask round it, is a hole; a region off the mask below 0.35 that meets it
# with no rim line and stays inside the polygon is a face): on c93e060 1.081 -> 0.579 % on the
# 50, 1.979 -> 1.418 % held out, 1.437 -> 0.517 % on 10 more (2 7.70 -> 0.56, 25 4.06 -> 0.66,
# 29 8.97 -> 0.41, 1018 8.00 -> 1.20, 1022 10.02 -> 0.82; none worse); on e10e089, before the
# wall test, hole_tint 2: 0.654 / 2.282 / 0.517, 2.5: 0.671 / 2.282 / 0.517, 3: 0.677, 4:
# 0.680 / 2.486; face_tint 0.25: 0.706 / 2.234 / 0.567, 0.45: 0.689 / 2.049 / 0.507 (a fringe
# along the outline, 43 0.39 -> 1.4).
# bend_width 25 (a straight channel off the mask, at most 25 px wide, crossing it from side to
# side: a bend's glare strip): 1.907 -> 1.833 % on the 50 (6: 5.68 -> 1.94 %), held out and
# 10 more the same masks; 21 takes a third of 6's strip, 31 the same as 25.
# rim_gap 30 (a straight rim piece carried on to the next one at most 30 px on closes that gap
# before the lines part the mask): 1.833 -> 1.830 % on the 50, 5.092 -> 5.059 % held out
# (1003 0.78 -> 0.11), 1.634 % on 10 more the same; 15 and 45 the same, 80 worse (1.888 /
# 5.059 / 1.680; 9 0.19 -> 1.46 %).
# hole_soft 5 with hole_soft_arc 180 (a thick, convex region of the mask that Canny edges of L*
# at 2 px, thresholds 5 and 2 median gradients, ring all round is a hole; so is the disc of an
# edge piece on a circle round 180 deg or more): 1.93 -> 1.67 % on the 50, 7.82 -> 7.60 % held
# out, 1.64 -> 1.44 % on 10 more (35 37.3 -> 28.6, 1018 22.4 -> 19.8, 1026 2.7 -> 0.8; none
# worse); the rings alone 1.81 / 7.73 / 1.64; hole_soft 4 the same, 6: 1.82 / 7.81;
# hole_soft_arc 150: 1.72 / 7.62 / 1.44 (1014 3.9 -> 4.1), 120 takes small glare patches too.
# bay_share 0.25 (a rim line or soft edge curving through 150 deg, the part on its convex
# side, rays from its chord along its arms leaving the mask within the chord's length through
# an outline with no line: the mask from it to that mouth is a bay, dropped if at most 25 % of
# the mask): 1.586 -> 1.298 % on the 50 (35 28.6 -> 15.8, 6 1.9 -> 0.3), 4.845 -> 2.705 % held
# out (1010 47.4 -> 5.2, 1014 3.9 -> 3.3), 1.437 % on 10 more the same; 0.35 the same, 0.5
# takes 1015's shadow patch (2.2 -> 41.9 %): bays 0.004 to 0.17 of their masks, false ones 0.40
# and 0.51.
# fallback_fill 0.95 and surround_overlap 0.3 are for ordinary photographs (a strongly
# textured table of another colour: workpiece_grasp_sim.photos, benchmarks/bench_photos.py);
# the sim's masks fill at most 0.87 of the polygon. surround_overlap 0.3 (the object's colours:
# its seeds' and those of pixels connected to them at least 0.9): photo-like scenes 4.97 /
# 8.09 / 16.89 -> 0.58 / 4.31 / 4.36 % (textured / lines / lines and shadow; GrabCut 0.70 /
# 1.56 / 1.18); the sim's 80 scenes 1.927 -> 1.931, 7.815 -> 7.840, 1.638 % the same (32 and
# 1000 by 0.3 and 0.5 % of their areas); 0.2 leaves a lines-and-shadow scene at 107 %.
segmentation_node:
  ros__parameters:
    method: rfc
    feature: lab
    lightness_weight: 1.0
    connectivity: 8
    sigma_psi: 1.0
    affinity_threshold: 0.0
    data_weight: 1.0
    k: 4.0
    k_ratio: 0.5
    k_steps: 3
    k_tolerance: 0.002
    seed_core: 0.5
    seed_share: 0.03
    seed_spread: 2.5
    seed_rim_depth: 0.25
    hole_level: 0.2
    hole_share: 0.1
    hole_margin: 9.0
    shading_scale: 8.0
    enclosed_weight: 1.0
    smoothing: 3.0
    scale: 3
    band_radius: 4
    rim_level: 4.0
    rim_width: 7
    rim_share: 0.5
    rim_gap: 30.0
    hole_arc: 120.0
    hole_cover: 0.6
    hole_step: 10.0
    hole_step_share: 0.07
    hole_soft: 5.0
    hole_soft_arc: 180.0
    face_level: 8.0
    face_hull: 0.9
    face_contrast: 0.0
    bay_share: 0.25
    patch_straight: 0.8
    patch_thin: 8.0
    hole_tint: 2.5
    face_tint: 0.35
    bend_width: 25
    fallback_fill: 0.95
    surround_overlap: 0.3
    histogram_bins: 16
    grabcut_iterations: 5
    max_image_pixels: 16000000
