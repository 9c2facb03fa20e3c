"""tse_hmi: the operator station (web HMI) of the twin screw extruder line.

Plain modules (no rclpy): :mod:`signals` (catalogue, quality, frame buffer), :mod:`alarms`
(ISA-18.2 alarm states), :mod:`auth` (users, roles, sessions, rate limits), :mod:`audit`
(operator-action log), :mod:`validation` (operator actions); :mod:`web_server` (aiohttp);
the thin ROS adapter :mod:`hmi_node`.
"""
