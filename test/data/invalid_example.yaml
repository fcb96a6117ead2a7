# A deliberately invalid configuration: the negative case of test_params.py and test_cli.py.
# Every one of these is wrong, and the loader must report all of them in one message.
allocator_node:
  ros__parameters:
    wheel_axes: [1.0, 0.0, 0.0,
                 0.0, 1.0, 0.0,
                 0.0, 0.0]                # 8 values: not 3 per wheel
    max_torque: [0.2, -0.1]               # negative limit [N m]
    max_momentum: [.nan]                  # NaN [N m s]
    allocation_law: 'minimax'             # not one of 'linf' | 'l2' | 'blend'
    blend_k: 1.5                          # outside [0, 1]
    tach_timeout: 0.0                     # must be > 0 [s]
    qos:
      depth: 0                            # must be >= 1
