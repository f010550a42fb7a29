"""The FlyCNS bus layer: packet codec, send gates, message caches, bit metering and QoS profiles."""
