# aec_msgs/msg/TorsionCommand as it was before `controller` and `seq` were appended: the layout
# that recordings made before then hold. The codec reads it from them; nothing sends it.
std_msgs/Header header
uint64 iteration
uint64 fixation
float64 cycloversion_deg
float64 cyclovergence_deg
float64 left_deg
float64 right_deg
float64 pre_cycloversion_deg
float64 pre_cyclovergence_deg
