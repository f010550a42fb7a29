# A node's report that it finished its part of a slot. A zero-payload acknowledgement: it
# stands in for the passage of time and counts no logical bits.
# A packet on the bus is its sender's report too, so limbs and coordinator ack a phase only
# when the packets cannot say it: a limb that sent nothing, a coordinator that did not send to
# every limb (refusals by the hard cap included). Each goes to whoever acts on it:
#   /bus/ack          EPISODE_START (every node) and SENSE (the sim): read by the bus
#   /bus/ack_ascend   ASCEND (a limb): read by the bus and the coordinator
#   /bus/ack_descend  DESCEND (the coordinator): read by the bus and the limbs

uint8 ROLE_SIM=0
uint8 ROLE_LIMB=1
uint8 ROLE_COORDINATOR=2
uint8 ROLE_CENTRAL=3
uint8 ROLE_RECORDER=4

std_msgs/Header header
uint32 bus_id          # the bus_id of the slots this node follows: a bus counts only its own nodes
uint8 role
uint8 limb             # for ROLE_LIMB: which limb
uint32 episode
uint32 step
uint8 phase            # the BusSlot phase that was completed
uint8 sent_mask        # packets this node sent in that phase (bit i = limb i)
uint8 refused_mask     # sends refused by the hard budget cap in that phase
uint32 rejected        # bad packets this node refused since its last ack (carried by its next ack)
bool episode_over      # sim only: the episode reached its step limit (a fall does not end it: S weighs later steps 0)
uint8[8] mac           # truncated HMAC-SHA256 of the rest of the message under the run's key (flycns_bridge.auth)
