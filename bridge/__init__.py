"""Zenoh <-> MAVLink for one vehicle (or many on one machine): the only place ENU meets NED (issue 4)."""
