"""The MuJoCo C peer of the E1/E2 env benchmark: the same scene stepped by MuJoCo's C library.

``peer_steps_per_second(env_name, mode, num_envs)`` builds the very MJCF scene the
JAX env uses (``envs.mjx.mjcf.scene_xml``) and times one env-step (one 1 s action
with its collision checks and five range rays) the C way:

- ``dynamic``: ``mujoco.rollout`` over ``threads`` threads steps ``num_envs`` scenes
  ``physics_substeps`` physics steps per action, with the same velocity servos;
  controls are computed open loop on the host (the heading the servos will reach
  is known in closed form), E2's capsules are driven through mocap controls (they
  bounce off the walls only; they cost nothing either way). Collisions come from a
  ``<contact>`` sensor on the robot geom (any contact means penetration, margin 0),
  the five rays from ``mj_multiRay`` at each action's end pose (``mj_kinematics``
  first), called from Python for every env-step.
- ``kinematic``: no physics, as in the JAX kinematic mode: the host computes the
  exact arc sub-poses (numpy, all envs at once); for every sub-pose ``mj_kinematics``
  and ``mj_collision`` find contacts, and ``mj_multiRay`` casts the rays at the end
  pose. These calls hold the GIL (two Python threads ran no faster than one here),
  so this peer runs on one thread.

Host-side only; imports MuJoCo lazily so that ``experiments.bench`` stays light.
"""

from __future__ import annotations

import math
import time


def _scene(env_name: str, mode: str):
    import dataclasses

    from envs.mjx.config import default_config
    from envs.mjx.mjcf import scene_xml

    config = dataclasses.replace(default_config(env_name), mode=mode)
    # The contact sensor is the peer's collision check; nothing else changes.
    xml = scene_xml(config).replace(
        "</actuator>",
        '</actuator>\n  <sensor><contact name="hit" geom1="robot" num="1" '
        'data="found" reduce="mindist"/></sensor>',
    )
    return config, xml


def _random_starts(layout, num_envs: int, rng):
    import numpy as np

    free = layout.free_points(1.0)
    xy = free[rng.integers(len(free), size=num_envs)]
    heading = rng.uniform(-math.pi, math.pi, num_envs)
    return np.concatenate([xy, heading[:, None]], axis=1)


def _headings(config, actions, start_heading):
    """Per action ``(v, ω)`` and the heading at each action's start, ``[N, T]``."""
    import numpy as np

    omegas = np.asarray(config.robot.omegas)[actions]
    duration = config.robot.action_duration
    theta0 = start_heading[:, None] + np.cumsum(omegas, axis=1) * duration - omegas * duration
    return omegas, theta0


def _mover_controls(layout, num_envs: int, num_steps: int, dt: float, rng):
    """``[N, num_steps, M, 2]`` capsule centres bouncing off the walls at constant speed."""
    import numpy as np

    m = layout.num_movers
    free = layout.free_points(0.6)
    pos = free[rng.integers(len(free), size=(num_envs, m))].astype(np.float64)
    angle = rng.uniform(-math.pi, math.pi, (num_envs, m))
    vel = layout.mover_speed * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    lo, hi = layout.mover_radius, layout.arena_size - layout.mover_radius
    out = np.empty((num_envs, num_steps, m, 2))
    for k in range(num_steps):
        pos = pos + vel * dt
        low, high = pos < lo, pos > hi
        pos = np.where(low, 2 * lo - pos, np.where(high, 2 * hi - pos, pos))
        vel = np.where(low | high, -vel, vel)
        out[:, k] = pos
    return out


def _cast_rays(model, data, poses, mover_xy, mover_mocap, robot_body, config, z):
    """Five ``mj_multiRay`` casts per pose; ``poses [P, 3]`` -> ``[P, S]`` ranges."""
    import mujoco
    import numpy as np

    from envs.mjx.mjcf import RAY_GEOMGROUP

    group = np.asarray(RAY_GEOMGROUP, np.uint8)
    offsets = np.asarray(config.robot.sensor_angles)
    num = len(offsets)
    geomid = np.zeros(num, np.int32)
    dist = np.zeros(num)
    out = np.empty((len(poses), num))
    max_range = config.robot.max_range
    for i, (x, y, theta) in enumerate(poses):
        data.qpos[:3] = (x, y, theta)
        if mover_xy is not None:
            data.mocap_pos[mover_mocap, :2] = mover_xy[i]
        mujoco.mj_kinematics(model, data)
        angles = theta + offsets
        vec = np.stack([np.cos(angles), np.sin(angles), np.zeros(num)], axis=1).ravel()
        mujoco.mj_multiRay(
            model,
            data,
            np.array([x, y, z]),
            vec,
            group,
            1,
            robot_body,
            geomid,
            dist,
            None,
            num,
            max_range,
        )
        out[i] = np.where(dist < 0, max_range, np.minimum(dist, max_range))
    return out


def _dynamic_call(config, xml, num_envs, num_steps, threads, rng):
    import mujoco
    import numpy as np
    from mujoco import rollout

    model = mujoco.MjModel.from_xml_string(xml)
    layout = config.layout
    substeps = config.physics_substeps
    dt = config.physics_timestep
    robot_body = model.body("robot").id
    z = float(config.robot.radius)
    mover_mocap = np.asarray(
        [model.body_mocapid[model.body(f"mover{i}").id] for i in range(layout.num_movers)], int
    )
    starts = _random_starts(layout, num_envs, rng)
    actions = rng.integers(0, config.robot.num_actions, (num_envs, num_steps))
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    data = mujoco.MjData(model)
    initial = np.empty((num_envs, mujoco.mj_stateSize(model, spec)))
    for i, pose in enumerate(starts):
        mujoco.mj_resetData(model, data)
        data.qpos[:3] = pose
        mujoco.mj_getState(model, data, initial[i], spec)
    datas = [mujoco.MjData(model) for _ in range(max(threads, 1))]
    runner = rollout.Rollout(nthread=threads if threads > 1 else 0)

    def call():
        # Host-side controls: world-frame servo targets along each physics step's
        # mid heading, as the JAX dynamic mode computes them in its loop.
        omegas, theta0 = _headings(config, actions, starts[:, 2])
        k = np.arange(substeps)
        mid = theta0[..., None] + omegas[..., None] * (k + 0.5) * dt  # [N, T, K]
        v = np.asarray(config.robot.action_speeds)[actions]  # [N, T]
        chord = (v * np.sinc(omegas * dt / (2 * np.pi)))[..., None]
        ctrl = np.stack(
            [
                chord * np.cos(mid),
                chord * np.sin(mid),
                np.broadcast_to(omegas[..., None], mid.shape),
            ],
            axis=-1,
        ).reshape(num_envs, num_steps * substeps, 3)
        control_spec = mujoco.mjtState.mjSTATE_CTRL
        movers = None
        if layout.num_movers:
            movers = _mover_controls(layout, num_envs, num_steps * substeps, dt, rng)
            mocap = np.concatenate(
                [movers, np.full(movers.shape[:-1] + (1,), 0.5)], axis=-1
            ).reshape(num_envs, num_steps * substeps, -1)
            ctrl = np.concatenate([ctrl, mocap], axis=-1)
            control_spec |= mujoco.mjtState.mjSTATE_MOCAP_POS
        state, sensordata = runner.rollout(
            model, datas, initial, ctrl, control_spec=int(control_spec)
        )
        hits = sensordata[..., 0].reshape(num_envs, num_steps, substeps) > 0
        ends = state[:, substeps - 1 :: substeps, 1:4].reshape(-1, 3)
        end_movers = None
        if movers is not None:
            end_movers = movers[:, substeps - 1 :: substeps].reshape(-1, layout.num_movers, 2)
        ranges = _cast_rays(model, datas[0], ends, end_movers, mover_mocap, robot_body, config, z)
        return hits, ranges

    return call, runner


def _kinematic_call(config, xml, num_envs, num_steps, rng):
    import mujoco
    import numpy as np

    model = mujoco.MjModel.from_xml_string(xml)
    layout = config.layout
    data = mujoco.MjData(model)
    robot_body = model.body("robot").id
    z = float(config.robot.radius)
    substeps = config.robot.num_substeps
    starts = _random_starts(layout, num_envs, rng)
    actions = rng.integers(0, config.robot.num_actions, (num_envs, num_steps))
    mover_mocap = np.asarray(
        [model.body_mocapid[model.body(f"mover{i}").id] for i in range(layout.num_movers)], int
    )

    def call():
        omegas, theta0 = _headings(config, actions, starts[:, 2])
        v, duration = np.asarray(config.robot.action_speeds)[actions], config.robot.action_duration
        # Exact arcs for every action's end and sub-steps, all envs at once.
        turn = omegas * duration
        chord = v * duration * np.sinc(turn / (2 * np.pi))
        step_xy = chord[..., None] * np.stack(
            [np.cos(theta0 + turn / 2), np.sin(theta0 + turn / 2)], axis=-1
        )
        start_xy = starts[:, None, :2] + np.cumsum(step_xy, axis=1) - step_xy
        t = np.arange(1, substeps + 1) * (duration / substeps)  # [K]
        sub_turn = omegas[..., None] * t
        sub_chord = v[..., None] * t * np.sinc(sub_turn / (2 * np.pi))
        sub_heading = theta0[..., None] + sub_turn
        sub_xy = start_xy[..., None, :] + sub_chord[..., None] * np.stack(
            [np.cos(theta0[..., None] + sub_turn / 2), np.sin(theta0[..., None] + sub_turn / 2)],
            axis=-1,
        )
        poses = np.concatenate([sub_xy, sub_heading[..., None]], axis=-1).reshape(-1, 3)
        hits = np.empty(len(poses), bool)
        for i, pose in enumerate(poses):
            data.qpos[:3] = pose
            mujoco.mj_kinematics(model, data)
            mujoco.mj_collision(model, data)
            hits[i] = data.ncon > 0
        ends = poses.reshape(num_envs, num_steps, substeps, 3)[:, :, -1].reshape(-1, 3)
        movers = None
        if layout.num_movers:
            movers = np.broadcast_to(
                np.asarray(layout.mover_starts), (len(ends), layout.num_movers, 2)
            )
        ranges = _cast_rays(model, data, ends, movers, mover_mocap, robot_body, config, z)
        return hits, ranges

    return call, None


def peer_steps_per_second(
    env_name: str = "e1",
    mode: str = "dynamic",
    num_envs: int = 64,
    *,
    num_steps: int = 10,
    threads: int = 2,
    repeats: int = 3,
    seed: int = 0,
) -> dict:
    """Env-steps per second of the MuJoCo C peer (module docstring) for one batch size.

    Args:
      env_name: "e1" or "e2"; mode: "dynamic" or "kinematic".
      num_envs: scenes stepped together; num_steps: actions per timed call.
      threads: ``mujoco.rollout`` threads (dynamic mode; kinematic runs on one).
      repeats: timed calls (after one warm-up); the median is reported.
    Returns:
      ``{"env", "mode", "num_envs", "num_steps", "threads", "median_s",
      "env_steps_per_s", "collision_rate", "peer"}``.
    """
    import statistics

    import numpy as np

    if mode not in ("dynamic", "kinematic"):
        raise ValueError(f"mode must be 'dynamic' or 'kinematic', got {mode!r}")
    if num_envs < 1 or num_steps < 1 or repeats < 1:
        raise ValueError("num_envs, num_steps and repeats must be >= 1")
    rng = np.random.default_rng(seed)
    config, xml = _scene(env_name, mode)
    if mode == "dynamic":
        call, runner = _dynamic_call(config, xml, num_envs, num_steps, threads, rng)
        used_threads = threads
        peer = "mujoco.rollout (C physics) + mj_multiRay"
    else:
        call, runner = _kinematic_call(config, xml, num_envs, num_steps, rng)
        used_threads = 1
        peer = "mj_kinematics + mj_collision per sub-step + mj_multiRay (C, Python loop)"
    try:
        hits, _ = call()
        samples = []
        for _ in range(repeats):
            start = time.perf_counter()
            hits, _ = call()
            samples.append(time.perf_counter() - start)
    finally:
        if runner is not None:
            runner.close()
    median = statistics.median(samples)
    return {
        "env": env_name,
        "mode": mode,
        "num_envs": num_envs,
        "num_steps": num_steps,
        "threads": used_threads,
        "median_s": median,
        "env_steps_per_s": num_envs * num_steps / median,
        "collision_rate": float(
            np.mean(np.any(np.asarray(hits).reshape(num_envs * num_steps, -1), axis=-1))
        ),
        "peer": peer,
    }


if __name__ == "__main__":  # a quick look: python -m experiments.bench.mjx_peer
    import sys

    for env_name in sys.argv[1:] or ["e1"]:
        for mode in ("kinematic", "dynamic"):
            for n in (1, 64, 256, 1024):
                r = peer_steps_per_second(env_name, mode, n)
                print(f"{env_name} {mode:9s} N={n:5d} {r['env_steps_per_s']:>10,.0f} env-steps/s")
