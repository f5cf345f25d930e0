"""The scenario configs shipped with SafeLand, installed as package data.

A command that takes a config accepts a path or the name of one of these files, with or
without ``.yaml`` (``scenario2-px4``); :func:`gcs.inputs.config_file` resolves names through
``importlib.resources``, so they work from any directory and from an installed wheel.

- ``scenario1.yaml``, ``scenario2.yaml``: the paper's two scenarios (static and moving UGVs)
  with the offline quadrotor's velocity-loop lag, for ``safeland simulate``.
- ``scenario1-px4.yaml``, ``scenario2-px4.yaml``: the same scenarios with the lag of PX4's
  velocity loop, for flights over MAVLink (``safeland demo``, ``safeland supervise``).
"""
