# aec_msgs/msg/TorsionCommand: the torsion of one iteration, degrees (C_L = Cs - Cg/2, C_R = Cs + Cg/2).
std_msgs/Header header
uint64 iteration
float64 cycloversion_deg
float64 cyclovergence_deg
float64 left_deg
float64 right_deg
