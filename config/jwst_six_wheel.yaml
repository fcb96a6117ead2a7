# JWST-like six-wheel array (Markley et al., Sec. IV.C): the hexagonal six-wheel geometry with
# its symmetry axis on body z and the spin axes at eta = 30 deg. Capacities
# d12 = 2.4962, d13 = 2.6186, d14 = 3 wheel limits: the worst direction has about 7 % less
# than at 35.26 deg (9.98 N m s here).
# `/**` applies to the node that gets this file whatever its name and namespace
# (-r __ns:=/sc1, -r __node:=rwa): pass it to the allocator only.
/**:
  ros__parameters:
    symmetric:
      count: 6                        # number of wheels [-]
      elevation_deg: 30.0             # spin-axis elevation above the xy plane [deg]
      axis: 'z'                       # symmetry axis, body frame ('x' | 'y' | 'z')
    max_torque: [0.2]                 # per-wheel torque limit [N m]
    max_momentum: [4.0]               # per-wheel momentum limit [N m s]
    wheel_inertia: [0.02]             # wheel spin inertia [kg m^2]
    allocation_law: 'linf'            # 'linf' | 'l2' | 'blend'
    control_rate_hz: 50.0             # allocation loop rate [Hz]
