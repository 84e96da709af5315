"""The E1/E2 MuJoCo MJX scenes, one module per job, imported one way:

- ``envs.mjx.config``: ``SceneConfig`` (and its validation), the defaults;
- ``envs.mjx.mjcf``: the MJCF text and the compiled ``mujoco.MjModel``, geom groups;
- ``envs.mjx.geometry``: collision geometry, exact clearance, E2's moving capsules;
- ``envs.mjx.scene``: ``SceneArrays`` (what an episode's scene is), the ``mjx.ray`` ranges;
- ``envs.mjx.tasks``: ``TaskState``, per-leg metrics, targets and the task's progress;
- ``envs.mjx.movers``: where an episode's movers start and how they move;
- ``envs.mjx.transitions``: the kinematic and the dynamic (``mjx.step``) transitions;
- ``envs.mjx.env``: ``MjxSceneEnv``, the brax env composing those four (``make_env``
  for the registry).
- ``envs.mjx.fleet_config``, ``fleet_geometry``, ``fleet``: K robots on one scene
  (``FleetConfig``; ray–disc ranges and simultaneous sub-step contacts; ``FleetEnv``,
  ``MjxSceneEnv`` with a leading robot axis).

``config <- mjcf <- geometry <- scene <- tasks, movers, transitions <- env <- fleet``; the
pictures and the HTML viewer are in ``envs/render.py``. This package imports none of
them, so that importing one module loads only what it needs.
"""
