# prophesee_event_msgs/Event (prophesee-ai/prophesee_ros_wrapper; the ROS 2 port keeps the layout).
uint16 x
uint16 y
time ts
bool polarity
