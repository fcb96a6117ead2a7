# Single-failure qualification of the six-wheel array (config/six_wheel.yaml): every wheel
# fails, at three times in the manoeuvre, in 50 dispersed slews each (6 x 3 x 50 = 900 runs).
#
#   rw-allocator campaign config/campaigns/single_failure.yaml --out out/camp
#
# A slew of 30 to 90 deg about an axis uniform on the sphere, the wheels started at dispersed
# speeds, the torque limits dispersed by +-10 % per wheel; the wheel stops giving torque at
# t = 0 (before the slew), 20 s (accelerating) or 60 s (coasting or braking), and the
# allocator is rebuilt without it 1 s later (the health monitor's persistence). It passes
# when the slew settles to 0.01 deg within 240 s.
campaign: single_failure
description: >-
  Six-wheel array, one wheel lost (no torque) at 0, 20 or 60 s, detected 1 s later;
  30-90 deg slews about random axes from dispersed wheel speeds and torque limits.
base:
  params_file: ../six_wheel.yaml
  parameters:
    control_rate_hz: 10.0             # the simulator's 0.1 s tick
scenario: slew90_x
runs: 50
seed: 20261225
parameters:
  failure.wheel: {grid: [0, 1, 2, 3, 4, 5]}
  failure.time: {grid: [0.0, 20.0, 60.0]}
  failure.detection_delay: 1.0
  failure.kind: no_torque
  scenario.slew_axis_B: {sphere: true}
  scenario.slew_angle_deg: {uniform: [30.0, 90.0]}
  scenario.initial_wheel_speeds: {normal: [0.0, 20.0], per_wheel: true}
  scenario.duration: 300.0
  max_torque: {uniform: [0.18, 0.22], per_wheel: true}
stop: {error_deg: 0.01, hold_s: 10.0}
time_limit_s: 120
requirements:
  slew_time_s: {max: 240.0}
  final_error_deg: {max: 0.01}
plots:
  map: [scenario.slew_angle_deg, failure.time]
  group: failure.wheel
