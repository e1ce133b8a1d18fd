# dvs_msgs/msg/EventArray (uzh-rpg/rpg_dvs_ros, as ported to ROS 2), for reading bags of DVS drivers.
std_msgs/Header header
uint32 height
uint32 width
dvs_msgs/Event[] events
