"""The aiming-point motion law (paper section III), its closed loop, replay and what-if.

- :mod:`.frames`: world / robot / camera optical frames and the camera mount.
- :mod:`.law`: eqs. (1)-(13), :class:`AimingParams`, :func:`aiming_point`.
- :mod:`.visibility`: the camera's field of view and range.
- :mod:`.simulate`: the unicycle closed loop, per-step records.
- :mod:`.metrics`: how well a path circles the objects.
- :mod:`.recording`: recorded runs (PCD folders + poses.csv, MCAP) read as frames, and written.
- :mod:`.replay`: recorded runs through the law; what-if re-simulation.
"""
