# Default configuration: the Swift-like hexagonal six-wheel array of Markley et al., Sec. IV.C.
# Six wheels evenly spaced in azimuth about the body x axis, every spin axis at
# eta = asin(1/sqrt(3)) = 35.26438968 deg above the body yz plane (paper Eq. 34).
# Envelope: 32 vertices (2 where six facets meet, 18 where four, 12 where three); the
# smallest capacity is d13 = 8/3 = 2.667 wheel limits (10.67 N m s, 0.533 N m here).
#
#   allocator_node --ros-args --params-file config/six_wheel.yaml
#   rw-allocator envelope config/six_wheel.yaml
# `/**` applies to the node that gets this file whatever its name and namespace
# (-r __ns:=/sc1, -r __node:=rwa): pass it to the allocator only.
/**:
  ros__parameters:
    symmetric:
      count: 6                        # number of wheels [-]
      elevation_deg: 35.26438968      # spin-axis elevation above the yz plane [deg]
      axis: 'x'                       # symmetry axis, body frame ('x' | 'y' | 'z')
    max_torque: [0.2]                 # per-wheel torque limit, one value for all [N m]
    max_momentum: [4.0]               # per-wheel momentum limit, one value for all [N m s]
    wheel_inertia: [0.02]             # wheel spin inertia, one value for all [kg m^2]
    allocation_law: 'linf'            # 'linf' (exact minimax) | 'l2' | 'blend'
    blend_k: 0.0                      # blend factor for 'blend', 0 = linf .. 1 = l2 [-]
    null_space:
      gain: 0.5                       # null-space momentum feedback gain [1/s]
      min_speed_separation: 0.0       # smallest kept wheel speed difference [rad/s]
      zero_speed_band: 0.0            # speed band around zero kept clear of [rad/s]
      zero_band_mode: 'avoid'         # 'avoid' (shift targets) | 'cross' (drive through)
    momentum_torque: 'derivative'     # momentum mode torques: 'derivative' | 'none'
    tach_timeout: 0.5                 # tachometer silence before a wheel is unmeasured [s]
    margin_warn: 0.1                  # warn below this envelope margin (1 - utilization) [-]
    control_rate_hz: 50.0             # allocation loop rate [Hz]
    qos:
      reliability: 'reliable'         # 'reliable' | 'best_effort' (read-only)
      depth: 10                       # keep-last history depth [-] (read-only)
