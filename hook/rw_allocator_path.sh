# colcon environment hook (colcon.pkg): the executables of lib/rw_allocator on PATH, so
# that rw-allocator and allocator_node run after `source install/setup.bash` without ros2cli.
_colcon_prepend_unique_value PATH "$COLCON_CURRENT_PREFIX/lib/rw_allocator"
