# prophesee_event_msgs/EventArray (prophesee-ai/prophesee_ros_wrapper).
std_msgs/Header header
uint32 height
uint32 width
prophesee_event_msgs/Event[] events
