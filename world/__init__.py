"""The world process of a gathering run: ground truth, motion, truncation, crashes, vision, the event log.

:mod:`world.model` holds the rules (pure, clock-free, shared with the sim
engine); :mod:`world.service` serves them over Zenoh (``python -m world``).
"""
