"""penps_sim: the wheeled-mobile-robot simulator and the paper's experiments.

Installed from the folder ``sim/`` under the name ``penps_sim``; subpackages by concern:
``robot`` (kinematics, dynamics, plants, MuJoCo), ``control`` (kinematic laws, inner
controllers, kernel host loops), ``world`` (trajectories, maps, planner), ``loops`` (kinematic
and closed loop, metrics), ``experiments``, ``plotting``, ``bench`` and ``cli`` (``penps sim``,
registered with penps as the plug-in command ``sim``).
"""
