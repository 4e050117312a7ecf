"""Zenoh sessions for every gather3d process: one place turns flags into a ``zenoh.Config``.

Dependencies point one way: the processes (world, robot_agent, observer,
orchestrator) use this package and :mod:`gather3d`; :mod:`gather3d` never
imports this one.
"""
