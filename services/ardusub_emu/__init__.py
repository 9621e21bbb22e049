"""ArduSub emulator for tests: MAVLink 2 over UDP with the project's 6-DOF dynamics behind it."""
