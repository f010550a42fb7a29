# Proprioception of one limb (/limb_i/state): local wiring from the sim to the limb node,
# not bus traffic, so it costs no logical bits. Order: abduction, hip, knee.

std_msgs/Header header
uint32 episode
uint32 step
uint8 limb                 # 0..3 = FR, FL, RR, RL
float32[3] joint_pos       # joint angle minus the home keyframe (rad)
float32[3] joint_vel       # joint velocity (rad/s)
float32[3] last_action     # the limb's previous policy action (unitless, target = home + 0.5 * action)
uint8[8] mac             # truncated HMAC-SHA256 of the rest of the message under the run's key (flycns_bridge.auth)
