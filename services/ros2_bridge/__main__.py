"""`python -m services.ros2_bridge`: the ROS 2 bridge."""

from services.ros2_bridge.service import main

if __name__ == "__main__":
    raise SystemExit(main())
