# Three orthogonal wheels, one along each body axis (paper Fig. 2). W is the identity, so the
# L-inf and L2 laws coincide and the envelope is a cube: 8 vertices, three facets at each,
# capacity 1 wheel limit along each body axis (4 N m s, 0.2 N m here).
#
# Numbers are written as doubles (1.0, not 1): ROS 2 types a YAML list of integers as an
# integer array, which a double-array parameter rejects.
# `/**` applies to the node that gets this file whatever its name and namespace
# (-r __ns:=/sc1, -r __node:=rwa): pass it to the allocator only.
/**:
  ros__parameters:
    wheel_names: ['rw_x', 'rw_y', 'rw_z']
    wheel_axes: [1.0, 0.0, 0.0,       # rw_x spin axis, body frame [-]
                 0.0, 1.0, 0.0,       # rw_y
                 0.0, 0.0, 1.0]       # rw_z
    max_torque: [0.2]                 # per-wheel torque limit [N m]
    max_momentum: [4.0]               # per-wheel momentum limit [N m s]
    wheel_inertia: [0.02]             # wheel spin inertia [kg m^2]
    allocation_law: 'linf'            # 'linf' | 'l2' | 'blend' (all equal for 3 wheels)
    control_rate_hz: 50.0             # allocation loop rate [Hz]
