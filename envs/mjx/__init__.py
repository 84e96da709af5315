"""The E1/E2 MuJoCo MJX scenes, one module per job, imported one way:

- ``envs.mjx.config``: ``SceneConfig`` (and its validation), the defaults;
- ``envs.mjx.mjcf``: the MJCF text and the compiled ``mujoco.MjModel``, geom groups;
- ``envs.mjx.geometry``: collision geometry, exact clearance, E2's moving capsules;
- ``envs.mjx.env``: ``MjxSceneEnv``, the brax env (``make_env`` for the registry).

``config <- mjcf <- geometry <- env``; the pictures and the HTML viewer are in
``envs/render.py``. This package imports none of them, so that importing one module
loads only what it needs.
"""
