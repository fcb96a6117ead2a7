# Example analyzers for diagnostic_aggregator (its aggregator_node, ros-<distro>-diagnostic-
# aggregator) with two spacecraft, each running its own allocator in its own namespace:
#
#   allocator_node --ros-args -r __ns:=/sc1 --params-file config/six_wheel.yaml
#   allocator_node --ros-args -r __ns:=/sc2 --params-file config/four_pyramid.yaml
#   ros2 run diagnostic_aggregator aggregator_node --ros-args \
#       --params-file config/diagnostic_aggregator.yaml
#
# Each allocator names its /diagnostics status after its fully qualified node name,
# '<node fqn>: allocation' (here '/sc1/allocator_node: allocation' and
# '/sc2/allocator_node: allocation'), with hardware_id = its `wheel_assembly` parameter, so the
# two never collide: /diagnostics_agg (rqt_robot_monitor) shows each under its own group,
# Spacecraft/SC1/Attitude control and Spacecraft/SC2/Attitude control.
#
# `expected` makes a silent allocator an error ("no data") instead of a missing line; `timeout`
# marks one stale after 5 s without a status (the allocator publishes at diagnostics_rate_hz,
# 5 Hz by default). A spacecraft with more allocators (a second wheel assembly, a renamed
# node with -r __node:=rwa_b) adds one name per node to its `expected` list.
#
# `/**` applies to the node that gets this file whatever its name and namespace: pass it to
# the aggregator only.
/**:
  ros__parameters:
    path: Spacecraft                  # root of the aggregated tree
    pub_rate: 1.0                     # /diagnostics_agg rate [Hz]
    sc1:
      type: diagnostic_aggregator/AnalyzerGroup
      path: SC1
      analyzers:
        allocation:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Attitude control
          expected: ['/sc1/allocator_node: allocation']
          timeout: 5.0                # stale after this long without a status [s]
    sc2:
      type: diagnostic_aggregator/AnalyzerGroup
      path: SC2
      analyzers:
        allocation:
          type: diagnostic_aggregator/GenericAnalyzer
          path: Attitude control
          expected: ['/sc2/allocator_node: allocation']
          timeout: 5.0
