<?xml version="1.0" encoding="UTF-8"?>
<!--
  SROS2 access-control policy of allocator_node: exactly the topics and services it uses.

  Make the node's permissions from it with a ROS 2 install whose middleware has DDS security
  (docs/security.md):

    ros2 security create_keystore keystore
    ros2 security create_enclave keystore /rw_allocator/allocator_node
    ros2 security create_permission keystore /rw_allocator/allocator_node \
        config/security/allocator_node.policy.xml

  Names are relative to the node's namespace (set ns below to it, e.g. /sc1), ~ is the node's
  own name; /clock is subscribed only with use_sim_time. Without the wheel_enabled topic or the
  reset_counters service (wheel_enabled_topic, reset_counters_service false), remove their
  lines too. Everything else on the domain then needs a permission of its own to talk to the
  node: a peer that may publish torque_command is given that topic, not set_parameters.
-->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/rw_allocator/allocator_node">
      <profiles>
        <profile ns="/" node="allocator_node">
          <topics subscribe="ALLOW">
            <topic>momentum_command</topic>
            <topic>torque_command</topic>
            <topic>torque_feedforward</topic>
            <topic>wheel_enabled</topic>
            <topic>wheel_speed_targets</topic>
            <topic>wheel_speeds</topic>
            <topic>wheel_speeds_array</topic>
            <topic>/clock</topic>
          </topics>
          <topics publish="ALLOW">
            <topic>/diagnostics</topic>
            <topic>achieved_torque</topic>
            <topic>allocation_fields</topic>
            <topic>allocation_status</topic>
            <topic>commanded_torque</topic>
            <topic>unallocated_torque</topic>
            <topic>wheel_commands</topic>
            <topic>wheel_speed_commands</topic>
            <topic>wheel_status</topic>
            <topic>wheel_torque_commands</topic>
            <topic>~config</topic>
            <topic>~envelope_markers</topic>
            <topic>~wheel_bounds</topic>
            <topic>~wheel_health</topic>
            <topic>~transition_event</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <services reply="ALLOW">
            <service>~change_state</service>
            <service>~describe_parameters</service>
            <service>~get_available_states</service>
            <service>~get_available_transitions</service>
            <service>~get_parameter_types</service>
            <service>~get_parameters</service>
            <service>~get_state</service>
            <service>~get_transition_graph</service>
            <service>~get_type_description</service>
            <service>~list_parameters</service>
            <service>~reset_counters</service>
            <service>~set_parameters</service>
            <service>~set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
