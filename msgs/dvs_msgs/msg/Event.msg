# Wire-compatible copy of uzh-rpg/rpg_dvs_ros dvs_msgs/Event (ROS 2 port).
uint16 x
uint16 y
builtin_interfaces/Time ts
bool polarity
