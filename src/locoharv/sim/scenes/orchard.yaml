# The paper's outdoor experiment (sec. VI-B): avocado trees at UC Riverside's Agricultural
# Experimental Station. Uneven ground, a row of trees whose leaves occlude fruit, wind.
# Every number is a physical parameter; docs/parameters.md lists them all with their sources.
name: orchard
description: Avocado tree row on uneven ground, leaf occlusion, gusty wind, perception on.
# The operator walks the robot to a stand-off pose; the fruit's pose comes from the camera.
approach: walk
perception: camera

terrain:
  kind: rough
  size_m: 20.0
  roughness_m: 0.03          # RMS height: a mown, rutted orchard floor
  wavelength_m: 1.2
  resolution_m: 0.1
  friction: 0.8
  rgba: [0.36, 0.33, 0.22, 1.0]

robot:
  start_xy_m: [0.0, 0.0]
  start_yaw_deg: 0.0
  # More sway than indoors: Spot keeps balance on uneven, soft ground.
  sway_amplitude_m: 0.006
  sway_angle_deg: 0.6
  sway_frequency_hz: 0.8
  # Leg odometry's drift (the LiDAR odometry's motion prior; sim/leg_odometry.py): assumed, of
  # the order reported for legged kinematic-inertial odometry (1-5 % of the distance walked).
  odometry_drift_fraction: 0.02
  odometry_yaw_drift_deg_per_m: 1.0

trees:
  count: 3
  row_x_m: 3.0
  spacing_m: 3.5
  position_jitter_m: 0.2
  trunk_height_m: [0.8, 1.1]
  trunk_radius_m: [0.06, 0.09]
  branches: [5, 7]
  branch_length_m: [0.7, 1.1]
  branch_radius_m: [0.025, 0.04]
  branch_elevation_deg: [15.0, 45.0]
  leaf_clusters_per_branch: [4, 6]
  leaf_cluster_radius_m: [0.09, 0.16]
  fruits_per_tree: [3, 5]
  fruit_anchor_height_m: [1.15, 1.5]
  front_facing_fruit: 0.8
  fruit_spacing_m: 0.18      # least distance between two fruit anchors on a tree

rocks: 25

# Hass avocados on their natural peduncles (defaults in sim/fruit.py, docs/fruit.md); four stem
# segments instead of five keep the 14-fruit orchard above 5x real time (docs/fruit.md, "Cost").
fruit:
  peduncle_segments: 4
  # The fruiting shoot the peduncle hangs from bends: a cantilever's tip stiffness 3EI/L³ with
  # green-wood E ≈ 3 GPa (Niklas 1992: living stems up to several GPa), an 8 mm shoot 25 cm
  # long (assumed; no measurement on Hass shoots at hand): 116 N/m, a 2 cm sag under a 0.25 kg
  # fruit. docs/fruit.md ("The fruiting shoot").
  shoot_stiffness_n_m: 115.0
  # The shoot's leaves take the wind at its tip. Avocado leaf blades are 10-20 cm by 2.5-7.5 cm
  # (Virginia Tech Dendrology, Persea americana), an ellipse of about 60 cm²; a fruiting shoot
  # keeps about six (assumed): 0.036 m² one side, half of it facing the wind at random
  # orientations. Foliage drag coefficient 0.4 (sim/wind.py).
  shoot_leaf_area_m2: 0.02

wind:
  enabled: true
  mean_speed_m_s: 1.5        # canopy-level mean wind on a calm-to-breezy day
  gust_speed_m_s: 3.0        # gusts to ~4.5 m/s (plus lateral turbulence)
  direction_deg: 90.0
  direction_jitter_deg: 40.0
  # Gust components from 0.25 to 8 s periods, their amplitudes by the von Kármán spectrum with
  # an integral length scale of about the canopy's height (Raupach, Finnigan & Brunet 1996): the
  # turbulence intensity comes out near 0.5 (σ_u ≈ 0.8 m/s at 1.5 m/s mean), and the 1-4 Hz
  # part shakes the fruit on its stem (sim/wind.py, docs/fruit.md).
  gust_periods_s: [0.25, 8.0]
  gust_components: 8
  turbulence_length_m: 2.0
  lateral_fraction: 0.3

lighting:
  sky: outdoor
  sun_elevation_deg: [30.0, 75.0]
  sun_intensity: [0.6, 0.9]
  ambient: [0.25, 0.4]
