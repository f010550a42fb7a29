# Joint command of one limb (/limb_i/command), from the limb node to the sim.
# Order: abduction, hip, knee.

std_msgs/Header header
uint32 episode
uint32 step
uint8 limb                   # 0..3 = FR, FL, RR, RL
float32[3] action            # raw policy action; the sim clips it to [-1, 1] if configured
float32[3] position_target   # home + action_scale * action (rad), for observers and drivers
