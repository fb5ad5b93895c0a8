"""CARLA Leaderboard 1.0 agents, unchanged: the adapter that drives them in sumodrive.

``--agent leaderboard:path/to/agent.py[:Class]`` runs a subclass of the Leaderboard's
``AutonomousAgent`` as ``leaderboard_evaluator.py`` does (see :mod:`.adapter`). The agent
file's own ``import carla`` and ``from leaderboard.autoagents import autonomous_agent``
find :mod:`.carla_api` and :mod:`.autonomous_agent`, which :func:`.aliases.install`
registers under CARLA's module names in the process that loads such an agent only; nothing
is installed. CARLA's frame (left-handed: y to the right, yaw clockwise) meets ours in
:mod:`networks.frames` and in :mod:`.sensors`, nowhere else.
"""
