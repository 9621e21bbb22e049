"""An emulated Ethernet Ping360 (ping-protocol over UDP) backed by the simulated sonar's physics."""
