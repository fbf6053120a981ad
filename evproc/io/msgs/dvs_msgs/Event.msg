# dvs_msgs/Event (uzh-rpg/rpg_dvs_ros): one event, its time in the ROS clock.
uint16 x
uint16 y
time ts
bool polarity
