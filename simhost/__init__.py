"""Simulated vehicles that speak MAVLink 2 over UDP, standing in for drones or SITL (issue 4)."""
