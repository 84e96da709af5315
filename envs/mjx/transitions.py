"""The transitions of an MJX scene: the kinematic one (exact arcs, exact clearance) and
the dynamic one (`mjx.step` physics), the physics state they run on, and the step rules
for poses that come from physics (`SceneTransitions`, a mixin over `MjxSceneEnv`)."""

from __future__ import annotations

from envs import _quiet  # noqa: F401  (before mujoco.mjx: keeps its chatter off stdout)

# isort: split
import jax
import jax.numpy as jnp
from mujoco import mjx

from envs import robot as rb
from envs.mjx.geometry import MoverState, robot_clearance
from envs.mjx.scene import SceneArrays, _mjx_promotion
from envs.reward import RewardConfig


def transition_from_poses(
    config: rb.RobotConfig,
    reward: RewardConfig,
    state: rb.RobotState,
    v: jax.Array,
    omega: jax.Array,
    poses: jax.Array,
    hits: jax.Array,
    target: jax.Array,
    key: jax.Array,
    ranges_fn: rb.RangesFn,
) -> rb.StepResult:
    """``robot.robot_step``'s rules for sub-step poses that come from physics.

    Same conventions as ``robot_step`` (stop at the last free sub-step, a target
    reached before the first collision wins, safe state on the true ranges), except
    that the path is the polyline through the physics poses: the goal test is the
    exact closest point of that polyline, and its length is the travelled distance.

    Args:
      config, reward: static configs; state: ``RobotState`` before the action.
      v, omega: ``[]`` f32 commanded speeds; poses: ``[K, 3]`` f32 physics poses at the
      ends of the K physics steps; hits: ``[K]`` bool, collision at each of them.
      target: ``[2]`` f32; key: range-noise key; ranges_fn: ``pose [3] -> [S]``.
    Returns:
      ``robot.StepResult``.
    """
    num = poses.shape[0]
    collided_any = jnp.any(hits)
    num_free = jnp.where(collided_any, jnp.argmax(hits), num)  # free sub-steps
    stop_pose = jnp.where(num_free > 0, poses[jnp.maximum(num_free - 1, 0)], state.pose)
    points = jnp.concatenate([state.pose[None, :2], poses[:, :2]], axis=0)
    start, end = points[:-1], points[1:]
    seg = end - start
    seg_len2 = jnp.sum(seg * seg, axis=-1)
    along = jnp.clip(
        jnp.sum((target[None, :] - start) * seg, axis=-1) / jnp.maximum(seg_len2, 1e-12), 0.0, 1.0
    )
    seg_dist = jnp.linalg.norm(target[None, :] - (start + along[:, None] * seg), axis=-1)
    valid = jnp.arange(num) < num_free
    closest = jnp.minimum(
        jnp.min(jnp.where(valid, seg_dist, jnp.inf)), jnp.linalg.norm(target - state.pose[:2])
    )
    reached = closest <= config.goal_radius
    travelled = jnp.sum(jnp.where(valid, jnp.sqrt(seg_len2), 0.0))
    return rb.finish_step(
        config,
        reward,
        state,
        v=v,
        omega=omega,
        stop_pose=stop_pose,
        collided_any=collided_any,
        reached=reached,
        travelled=travelled,
        target=target,
        key=key,
        ranges_fn=ranges_fn,
    )


def _min_contact_distance(data: mjx.Data) -> jax.Array:
    """Smallest signed distance over the model's contact candidates, ``[]`` f32."""
    contact = data._impl.contact
    if contact.dist.shape[0] == 0:
        return jnp.asarray(jnp.inf, jnp.float32)
    return jnp.min(contact.dist)


class SceneTransitions:
    """`MjxSceneEnv`'s transitions (needs its `config`, `num_movers`, `mover_mocap`,
    `_data_template`, `_ranges` and `_cast`)."""

    def _physics_data(self, scene: SceneArrays, pose: jax.Array, movers: MoverState) -> mjx.Data:
        data = self._data_template
        qpos = data.qpos.at[:3].set(pose)
        mocap = data.mocap_pos
        if self.num_movers:
            z = jnp.broadcast_to(scene.geometry.mover_z, (self.num_movers, 1))
            mocap = mocap.at[self.mover_mocap].set(jnp.concatenate([movers.pos, z], axis=-1))
        return data.replace(qpos=qpos, qvel=jnp.zeros_like(data.qvel), mocap_pos=mocap)

    def _reset_physics(
        self,
        scene: SceneArrays,
        data: mjx.Data,
        done: jax.Array,
        pose: jax.Array,
        movers: MoverState,
    ) -> mjx.Data:
        """Where ``done``, put ``data`` back to rest at ``pose`` with the movers placed.

        Only the state that ``mjx.step`` reads is reset; every other field of
        ``mjx.Data`` is recomputed from it by the next step (a select over the whole
        pytree would cost as much as a physics step at large batch sizes).
        """
        fresh = self._physics_data(scene, pose, movers)
        return data.replace(
            qpos=jnp.where(done, fresh.qpos, data.qpos),
            qvel=jnp.where(done, fresh.qvel, data.qvel),
            act=jnp.where(done, fresh.act, data.act),
            qacc_warmstart=jnp.where(done, fresh.qacc_warmstart, data.qacc_warmstart),
            mocap_pos=jnp.where(done, fresh.mocap_pos, data.mocap_pos),
            time=jnp.where(done, fresh.time, data.time),
        )

    def _kinematic_transition(self, scene, robot_state, action, target, mover_path, key):
        """``robot_step`` with ``scene``'s exact clearance test; ``mover_path [K + 1, M, 2]``."""
        geometry = scene.geometry

        def collides_fn(poses):  # [K, 3] at t_1..t_K, movers at the same times
            return jax.vmap(lambda p, m: robot_clearance(geometry, p[:2], m) < 0)(
                poses, mover_path[1:]
            )

        return rb.robot_step(
            self.config.robot,
            self.config.reward,
            robot_state,
            action,
            target,
            key,
            lambda p: self._ranges(scene, p, mover_path[-1]),
            collides_fn,
        )

    def _dynamic_transition(self, scene, data, robot_state, action, target, mover_path, key):
        """``physics_substeps`` ``mjx.step`` calls on ``scene``'s model, then the shared
        reward/metrics logic."""
        config, model = self.config, scene.mjx_model
        dt = config.physics_timestep
        v, omega = rb.action_velocity(config.robot, action)
        # Chord speed of one physics step along its mid heading: a servo that tracks
        # it exactly reproduces the arc of envs/robot.py at the step ends.
        chord = v * jnp.sinc(omega * dt / (2 * jnp.pi))
        z = jnp.broadcast_to(scene.geometry.mover_z, (self.num_movers, 1))

        def physics_step(d, mover_xy):
            heading = d.qpos[2] + omega * (dt / 2)
            ctrl = jnp.stack([chord * jnp.cos(heading), chord * jnp.sin(heading), omega])
            if self.num_movers:
                mocap = d.mocap_pos.at[self.mover_mocap].set(jnp.concatenate([mover_xy, z], -1))
                d = d.replace(mocap_pos=mocap)
            with _mjx_promotion():
                d = mjx.step(model, d.replace(ctrl=ctrl.astype(d.ctrl.dtype)))
            # mjx.step collides the pose it starts from (t_{k-1}).
            return d, (d.qpos[:3], _min_contact_distance(d) < 0)

        data, (poses, hits_before) = jax.lax.scan(physics_step, data, mover_path[:-1])
        # The end pose: mocap at t_K, fresh geom poses, one more collision pass.
        if self.num_movers:
            mocap = data.mocap_pos.at[self.mover_mocap].set(
                jnp.concatenate([mover_path[-1], z], -1)
            )
            data = data.replace(mocap_pos=mocap)
        with _mjx_promotion():
            data = mjx.collision(model, mjx.kinematics(model, data))
        hits = jnp.concatenate([hits_before[1:], (_min_contact_distance(data) < 0)[None]])
        poses = poses.at[:, 2].set(rb.wrap_angle(poses[:, 2]))
        out = transition_from_poses(
            config.robot,
            config.reward,
            robot_state,
            v,
            omega,
            poses,
            hits,
            target,
            key,
            lambda p: self._cast(scene, data, p),
        )
        # Keep the physics state on the env's pose: yaw wrapped (a hinge has no limit,
        # so float32 would lose precision over long episodes) and, after a collision,
        # the robot back at its last free sub-step, at rest, as robot_step leaves it.
        qpos = data.qpos.at[2].set(rb.wrap_angle(data.qpos[2]))
        qpos = jnp.where(out.collided, qpos.at[:3].set(out.state.pose), qpos)
        qvel = jnp.where(out.collided, jnp.zeros_like(data.qvel), data.qvel)
        return out, data.replace(qpos=qpos, qvel=qvel)
