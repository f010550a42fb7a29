# Slot control of the time-triggered bus (/bus/slot and the per-phase /bus/slot_sense,
# /bus/slot_descend, /bus/slot_act), published by the bus node.
# A receiver cannot tell "not sent" from "not yet arrived"; the bus closes each slot and
# says which senders used it, as a TTCAN or FlexRay schedule does. Costs no logical bits.
# In lockstep the receivers hear every sender's report (packet or SlotAck) themselves, so the
# bus publishes only EPISODE_START, SENSE of step 0 and STOP; realtime adds the deadlines.

uint8 PHASE_EPISODE_START=0  # everyone resets to `episode` and acks once ready
uint8 PHASE_SENSE=1          # sim publishes the state of `step` (lockstep: step 0 only, then it
                             # steps as soon as the four joint commands are in); /bus/slot_sense
uint8 PHASE_ASCEND=2         # never published: the phase a limb acks when it sent no packet
uint8 PHASE_DESCEND=3        # ascending slot closed: the coordinator coordinates and descends
uint8 PHASE_ACT=4            # descending slot closed: the limbs act
                             # (realtime only: published at the close, deferred to the deadline
                             # when every packet was sent, for a receiver that lost one)
uint8 PHASE_STOP=5           # the run is over: nodes flush their records and exit

std_msgs/Header header
uint32 bus_id          # the run of the bus that published this slot (random per start): a node
                       # follows the bus it first heard, so a second graph on the domain cannot steer it
uint32 episode
uint32 step
uint8 phase
uint8 sent_mask        # bit i set: limb i's packet was sent in the slot that just closed
                       # (realtime: the senders the bus had heard from by the deadline)
builtin_interfaces/Time deadline  # wait for the packets in sent_mask until then (wall clock);
                                  # zero = lockstep: wait for them however long it takes
