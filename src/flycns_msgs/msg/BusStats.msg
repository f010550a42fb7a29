# Bus statistics (/bus/stats), published by the bus once per closed control step.
# Logical bits are the budgeted 1028 per packet; wire bytes are the serialized CDR sizes.

std_msgs/Header header
uint32 episode
uint32 step

# This step, per direction.
uint32 ascending_bits
uint32 descending_bits
uint8 ascending_packets
uint8 descending_packets
uint32 ascending_wire_bytes
uint32 descending_wire_bytes
uint8[4] ascending_sent_mask_limbs    # 1 where limb i sent this step (index = limb)
uint8[4] descending_sent_mask_limbs
uint32 rejected_packets               # packets refused by validation this step (any reason)
uint32 unauthenticated_packets        # of those, packets whose MAC did not verify
uint32 refused_over_budget            # packets refused by the hard budget cap this step
uint32 missed_deadline                # packets sent (header stamp) after their slot's deadline (realtime)

# Running totals since the bus started.
uint64 total_steps
uint64 total_ascending_bits
uint64 total_descending_bits
uint64 total_packets
uint64 total_wire_bytes
uint64 total_rejected
uint64 total_unauthenticated
uint64 total_refused_over_budget
uint64 total_missed_deadline
float64 mean_bits_per_step

# The budget, in logical bits per step (0 = unmetered).
float64 budget_bits_per_step

# Whether packets carry a verified MAC, and how many publishers on the eight packet topics are
# not the graph's own (a node name the topic table does not name as the writer, or one too many).
bool authenticated
uint8 foreign_publishers

uint8[8] mac           # truncated HMAC-SHA256 of the rest of the message under the run's key (flycns_bridge.auth)
