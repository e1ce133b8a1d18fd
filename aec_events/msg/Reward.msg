# aec_msgs/msg/Reward: the reward of one iteration (paper Eq. 7) and the error of each scale.
std_msgs/Header header
uint64 iteration
float64 reward
float64[] scale_errors
