"""One robot process: its clock and frame, the Look -> Compute -> Move loop, its Zenoh link.

``python -m robot_agent --config RUN_DIR/config.json --robot-id K --connect ENDPOINT``.
The robot sees only positions relative to itself, in world axes, which it maps
into its own frame (origin at itself); it never learns its global position or
any identity, and the world never learns its frame.
"""
