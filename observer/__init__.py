"""The observer: a run as something a person can watch and a program can check.

- :mod:`observer.state` replays events into the swarm's ground truth and its metrics (pure);
- :mod:`observer.decisions` gives each decision's geometry in the world frame (pure);
- :mod:`observer.matching` pairs world decisions with telemetry or recomputes them (pure);
- :mod:`observer.untrusted` checks everything received before it changes anything, and counts what fails;
- :mod:`observer.recording` is the only module that decides what is logged to Rerun; it sends the rows
  logged many times a run through :mod:`observer.columns` (as columns, in few chunks, memory bounded);
- :mod:`observer.live` and :mod:`observer.main` are the ``python -m observer`` process;
- :mod:`observer.rebuild` rebuilds a recording from the event log (``gather3d record``);
- :mod:`observer.report` draws the PNG pictures and writes ``report.md`` (``gather3d report``).
"""
