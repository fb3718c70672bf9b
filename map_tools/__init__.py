"""Maps: occupancy grids, ROS map files, worlds and tracks."""
