# Elevation sweep of symmetric arrays of 4, 5 and 6 wheels: which spin-axis elevation slews
# fastest, over slews about random axes (3 counts x 5 elevations x 20 slews = 300 runs).
#
#   rw-allocator campaign config/campaigns/elevation_sweep.yaml --out out/elevation
#
# The wheels of config/six_wheel.yaml (0.2 N m, 4 N m s) on a cone about body x; a 60 deg
# slew about an axis uniform on the sphere from wheels at rest. The box plots group the runs
# by wheel count and elevation; the pass map shows where the 150 s slew requirement holds.
campaign: elevation_sweep
description: >-
  Symmetric arrays of 4, 5 and 6 wheels at 15 to 55 deg elevation; 60 deg slews about
  random axes from rest.
base:
  params_file: ../six_wheel.yaml
  parameters:
    control_rate_hz: 10.0
scenario: slew90_x
runs: 20
seed: 4056
parameters:
  symmetric.count: {grid: [4, 5, 6]}
  symmetric.elevation_deg: {grid: [15.0, 25.0, 35.26438968, 45.0, 55.0]}
  scenario.slew_axis_B: {sphere: true}
  scenario.slew_angle_deg: 60.0
  scenario.duration: 300.0
stop: {error_deg: 0.01, hold_s: 10.0}
time_limit_s: 120
requirements:
  slew_time_s: {max: 150.0}
plots:
  map: [symmetric.elevation_deg, symmetric.count]
