"""The bench's own CAN nodes (gateway, arming, demand) and the nodes in one compiled in-process loop."""
