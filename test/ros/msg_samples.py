"""Deterministic sample of every flycns_msgs type, shared by the publisher and the checker."""
import numpy as np
from flycns_msgs import msg as fm

TOPICS = {
    "/test/bus_packet": fm.BusPacket,
    "/test/limb_state": fm.LimbState,
    "/test/body_state": fm.BodyState,
    "/test/limb_command": fm.LimbCommand,
    "/test/bus_stats": fm.BusStats,
    "/test/bus_slot": fm.BusSlot,
    "/test/slot_ack": fm.SlotAck,
}


def _fill(msg, seed: int):
    """Give every field a distinct value derived from its name and the seed."""
    rng = np.random.default_rng(seed)
    for name, kind in msg.get_fields_and_field_types().items():
        if name == "header":
            msg.header.frame_id = f"frame_{seed}"
            msg.header.stamp.sec = 1000 + seed
            msg.header.stamp.nanosec = 123456 + seed
        elif kind == "builtin_interfaces/Time":
            getattr(msg, name).sec = 2000 + seed
            getattr(msg, name).nanosec = 777 + seed
        elif "[" in kind:  # fixed-size arrays, e.g. "float[32]", "uint8[4]"
            base, n = kind[:-1].split("[")
            n = int(n)
            if base in ("float", "float32"):
                setattr(msg, name, rng.standard_normal(n).astype(np.float32))
            else:
                setattr(msg, name, rng.integers(0, 2, n).astype(np.uint8))
        elif kind == "boolean":
            setattr(msg, name, bool(rng.integers(0, 2)))
        elif kind in ("float64", "double"):
            setattr(msg, name, float(rng.standard_normal()))
        elif kind in ("uint8", "octet"):
            setattr(msg, name, int(rng.integers(0, 4)))
        elif kind.startswith("uint"):
            setattr(msg, name, int(rng.integers(0, 2**31)))
        else:
            raise TypeError(f"no sample rule for {name}: {kind}")
    return msg


def samples():
    return {topic: _fill(cls(), seed) for seed, (topic, cls) in enumerate(TOPICS.items())}
