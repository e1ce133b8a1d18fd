# dvs_msgs/msg/Event (uzh-rpg/rpg_dvs_ros, as ported to ROS 2), for reading bags of DVS drivers.
uint16 x
uint16 y
builtin_interfaces/Time ts
bool polarity
