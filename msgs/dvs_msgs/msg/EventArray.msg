# Wire-compatible copy of uzh-rpg/rpg_dvs_ros dvs_msgs/EventArray (ROS 2 port).
std_msgs/Header header
uint32 height
uint32 width
Event[] events
