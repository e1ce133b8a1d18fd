# aec_msgs/msg/Gaze: commanded version, tilt, vergence (the efference copy), degrees.
std_msgs/Header header
uint64 fixation             # saccade number
string phase                # "pre": before the saccade; "post": after it
float64 version_deg
float64 tilt_deg
float64 vergence_deg
