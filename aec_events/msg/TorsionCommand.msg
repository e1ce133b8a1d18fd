# aec_msgs/msg/TorsionCommand: the torsion of one iteration, degrees (C_L = Cs - Cg/2, C_R = Cs + Cg/2),
# after saccade `fixation`, and the torsion its pre-saccadic windows are seen with; `controller` names the
# controller that sent it and `seq` numbers its commands from 1 (0: not numbered). The last two were
# appended later: TorsionCommandV0.msg is the layout before them, which old recordings hold.
std_msgs/Header header
uint64 iteration
uint64 fixation
float64 cycloversion_deg
float64 cyclovergence_deg
float64 left_deg
float64 right_deg
float64 pre_cycloversion_deg
float64 pre_cyclovergence_deg
string controller
uint64 seq
