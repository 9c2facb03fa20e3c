"""Plant simulator of the ZSK-25 twin screw extruder (thesis grey-box models) and its ROS node."""
