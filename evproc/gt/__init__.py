"""Ground-truth readers (NMEA, CSV, ROS bags, TUM, EuRoC) and geodesy."""
