"""MAVLink bridge: an ArduSub vehicle in the simulator's place on the bus (nav/state, thrusters/cmd)."""
