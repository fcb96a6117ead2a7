# The default six-wheel array with real wheels' limits: a motor power limit, a speed
# limit, Basilisk's friction model compensated by feed-forward, and the wheel health monitor.
# Every value below is a per-wheel list (one value for all wheels, or one per wheel) unless
# it says otherwise; 0 means "no such limit".
#
#   allocator_node --ros-args --params-file config/six_wheel_real_wheels.yaml
#   rw-allocator envelope config/six_wheel_real_wheels.yaml --speeds 190,-120,0,60,0,-120
/**:
  ros__parameters:
    symmetric:
      count: 6                        # number of wheels [-]
      elevation_deg: 35.26438968      # spin-axis elevation above the yz plane [deg]
      axis: 'x'                       # symmetry axis, body frame ('x' | 'y' | 'z')
    max_torque: [0.2]                 # motor torque limit (Basilisk u_max) [N m]
    max_momentum: [4.0]               # momentum limit [N m s]: 200 rad/s at 0.02 kg m^2
    wheel_inertia: [0.02]             # wheel spin inertia [kg m^2]
    min_torque: [0.0]                 # deadband (Basilisk u_min) [N m], 0: none
    power_limit: [15.0]               # motor power limit (Basilisk P_max) [W], 0: none
    max_speed: [190.0]                # speed limit (Basilisk Omega_max) [rad/s], 0: none
    friction:
      coulomb: [0.001]                # Coulomb friction (Basilisk fCoulomb) [N m]
      static: [0.0]                   # static friction (fStatic) [N m], 0: no Stribeck peak
      stribeck_speed: [0.0]           # Stribeck speed (betaStatic) [rad/s], 0: no Stribeck
      viscous: [5.0e-6]               # viscous friction (cViscous) [N m s/rad]
      feedforward: true               # add the modelled friction's opposite, in the bounds
    allocation_law: 'linf'            # 'linf' (exact minimax) | 'l2' | 'blend'
    null_space:
      gain: 0.5                       # null-space momentum feedback gain [1/s]
    control_rate_hz: 50.0             # allocation loop rate; the bounds' horizon [Hz]
    health:
      mode: 'report'                  # 'off' | 'report' (diagnostics) | 'disable' (reconfigure)
      loss_threshold: 0.3             # flag a torque effectiveness below 1 - this [-]
      persistence: 1.0                # beyond the threshold this long: failed [s]
      filter_time: 0.5                # regression window / residual filter time constant [s]
      min_excitation: 0.05            # readings below this fraction of max_torque are mute [-]
