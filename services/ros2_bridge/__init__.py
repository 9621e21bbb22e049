"""ROS 2 bridge: the vehicle's state, images, thrust, decisions and transforms as ROS 2 topics on DDS."""
