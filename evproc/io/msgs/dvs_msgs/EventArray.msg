# dvs_msgs/EventArray (uzh-rpg/rpg_dvs_ros).
std_msgs/Header header
uint32 height
uint32 width
dvs_msgs/Event[] events
