"""The models shipped with penps, installed as the package ``penps_models``.

``pidmc.penps`` (the PIDMC membrane controller), ``examples/`` (example systems) and ``maps/``
(grid maps of the closed-loop experiments) are package data; code finds them with
``importlib.resources.files("penps_models")`` (see :func:`penps_sim.shipped.shipped_path`).
"""
