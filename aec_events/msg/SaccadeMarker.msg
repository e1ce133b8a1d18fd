# aec_msgs/msg/SaccadeMarker: a saccade's plan, onset or offset. header.stamp is the sensor time.
std_msgs/Header header
string kind                 # "plan" | "onset" | "offset"
uint64 fixation             # saccade number
float64[2] target_left_px   # plan only: the target's pixel (x, y) in each eye, before torsion
float64[2] target_right_px
