# aec_msgs/msg/TorsionCommand: the torsion of one iteration, degrees (C_L = Cs - Cg/2, C_R = Cs + Cg/2),
# after saccade `fixation`, and the torsion its pre-saccadic windows are seen with.
std_msgs/Header header
uint64 iteration
uint64 fixation
float64 cycloversion_deg
float64 cyclovergence_deg
float64 left_deg
float64 right_deg
float64 pre_cycloversion_deg
float64 pre_cyclovergence_deg
