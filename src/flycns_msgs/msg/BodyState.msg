# Body-level state and task command for the coordinator (/body/state).
# These are the coordinator's global observations o^G; they cost no logical bits.

std_msgs/Header header
uint32 episode
uint32 step
float32[3] linvel_local    # base linear velocity in the body frame (m/s)
float32[3] gyro            # base angular velocity from the IMU gyro (rad/s)
float32[3] gravity         # gravity direction in the IMU frame (unit vector)
float32[3] command         # [vx (m/s), vy (m/s), yaw rate (rad/s)]
uint8[8] mac             # truncated HMAC-SHA256 of the rest of the message under the run's key (flycns_bridge.auth)
