"""The node runtime the three nodes share: real-time loop, lockstep, node CLI, transports, MAVLink component."""
