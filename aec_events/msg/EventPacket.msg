# event_camera_msgs/msg/EventPacket (ros-event-camera/event_camera_msgs, ROS 2), shipped so the
# codec works without a ROS installation. With encoding "evt3", events holds EVT 3.0 words.
std_msgs/Header header
uint32 height
uint32 width
uint64 seq
uint64 time_base
string encoding
bool is_bigendian
uint8[] events
