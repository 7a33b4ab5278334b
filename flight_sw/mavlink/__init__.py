"""The MAVLink ground link's adapter: pymavlink, the UDP socket, the uplink handler (docs/mavlink.md).

The flight-software side of the link is the scheduled ``mavlink`` task (flight_sw/apps/mavlink/task.py),
which is pure; everything here runs between minor frames, in the executive's post-frame hook.
"""
