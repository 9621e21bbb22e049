"""Physics simulator: 6-DOF Fossen model of the vehicle in a scenario world, on the bus."""
