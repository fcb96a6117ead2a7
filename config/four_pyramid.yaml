# Four-wheel pyramid of Markley et al., Sec. IV.B: four wheels evenly spaced in azimuth
# about the body x axis, every spin axis at eta = asin(1/sqrt(3)) = 35.26438968 deg above
# the body yz plane. Envelope: 14 vertices (6 where four facets meet, 8 where three); the
# smallest capacity is d12 = d13 = sqrt(8/3) = 1.633 wheel limits (6.53 N m s here).
# `/**` applies to the node that gets this file whatever its name and namespace
# (-r __ns:=/sc1, -r __node:=rwa): pass it to the allocator only.
/**:
  ros__parameters:
    symmetric:
      count: 4                        # number of wheels [-]
      elevation_deg: 35.26438968      # spin-axis elevation above the yz plane [deg]
      axis: 'x'                       # symmetry axis, body frame ('x' | 'y' | 'z')
    max_torque: [0.2]                 # per-wheel torque limit [N m]
    max_momentum: [4.0]               # per-wheel momentum limit [N m s]
    wheel_inertia: [0.02]             # wheel spin inertia [kg m^2]
    allocation_law: 'linf'            # 'linf' | 'l2' | 'blend'
    control_rate_hz: 50.0             # allocation loop rate [Hz]
