# L-inf vs L2 vs blend under motor power limits: the same dispersed slews with each law
# (3 laws x 60 slews = 180 runs), on the six-wheel array with a power limit of 6 to 20 W per
# motor (one value for all, dispersed per run).
#
#   rw-allocator campaign config/campaigns/law_power.yaml --out out/law_power
#
# Above P / tau_max rad/s a wheel gives less than tau_max; the allocator's bounds follow it.
# The box plots compare the laws' slew times, the pass map the power limit and slew angle.
campaign: law_power
description: >-
  Six-wheel array with a 6-20 W motor power limit: linf, l2 and blend (k 0.5) on the same
  dispersed 45-120 deg slews.
base:
  params_file: ../six_wheel.yaml
  parameters:
    control_rate_hz: 10.0
    blend_k: 0.5
scenario: power_limited
runs: 60
seed: 31415
parameters:
  allocation_law: {grid: [linf, l2, blend]}
  power_limit: {uniform: [6.0, 20.0]}
  scenario.slew_axis_B: {sphere: true}
  scenario.slew_angle_deg: {uniform: [45.0, 120.0]}
  scenario.duration: 420.0
stop: {error_deg: 0.01, hold_s: 10.0}
time_limit_s: 120
requirements:
  slew_time_s: {max: 300.0}
plots:
  map: [power_limit, scenario.slew_angle_deg]
  group: allocation_law
