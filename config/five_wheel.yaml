# Six minus one (Markley et al., Sec. IV.D): the six-wheel array of six_wheel.yaml after wheel
# rw6 failed, written out as five explicit spin axes (columns 1-5 of the paper's Eq. 34 at
# eta = 35.26438968 deg: s = sin(eta) = 1/sqrt(3), c = cos(eta) = sqrt(2/3)) so that the
# file reads as what the spacecraft has. The same geometry is six_wheel.yaml with
# `enabled: [true, true, true, true, true, false]`.
# Envelope: 22 vertices; the smallest capacity is d24 = 5 c s / sqrt(1 + 3 s^2) = 5/3 wheel
# limits, 5/8 of the full six-wheel array's 8/3 (6.67 N m s here).
# `/**` applies to the node that gets this file whatever its name and namespace
# (-r __ns:=/sc1, -r __node:=rwa): pass it to the allocator only.
/**:
  ros__parameters:
    wheel_names: ['rw1', 'rw2', 'rw3', 'rw4', 'rw5']
    wheel_axes: [0.5773502692, 0.0, 0.8164965809,            # rw1, azimuth 0 deg [-]
                 0.5773502692, 0.7071067812, 0.4082482905,   # rw2, azimuth 60 deg
                 0.5773502692, 0.7071067812, -0.4082482905,  # rw3, azimuth 120 deg
                 0.5773502692, 0.0, -0.8164965809,           # rw4, azimuth 180 deg
                 0.5773502692, -0.7071067812, -0.4082482905] # rw5, azimuth 240 deg
    max_torque: [0.2]                 # per-wheel torque limit [N m]
    max_momentum: [4.0]               # per-wheel momentum limit [N m s]
    wheel_inertia: [0.02]             # wheel spin inertia [kg m^2]
    allocation_law: 'linf'            # 'linf' | 'l2' | 'blend'
    control_rate_hz: 50.0             # allocation loop rate [Hz]
