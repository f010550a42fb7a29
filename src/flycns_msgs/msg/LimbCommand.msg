# Joint command of one limb (/limb_i/command), from the limb node to the sim.
# Order: abduction, hip, knee.

std_msgs/Header header
uint32 episode
uint32 step
uint8 limb                   # 0..3 = FR, FL, RR, RL
float32[3] action   # policy action; the sim clips it to [-1, 1] and drives the joints to the
                    # position target home + 0.5 * action (rad), Kp 35, Kd 0.5 (flycns_sim config)
uint8[8] mac             # truncated HMAC-SHA256 of the rest of the message under the run's key (flycns_bridge.auth)
