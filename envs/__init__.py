"""Path-planning environments behind brax's `Env` contract (grid maps, MJX scenes E1/E2).

`envs.make(name, **overrides)` builds one; `envs.list_envs()` names them;
`envs.default_config(name)` shows what can be overridden. Scenes register themselves
here with `envs.register(name, factory, default_config_fn)` (lazy "module:attr"
strings keep heavy scenes unloaded until made).
"""

from envs import _quiet  # noqa: F401  (first: keeps MJX's import chatter off stdout)
from envs.registry import default_config, describe, list_envs, make, register  # noqa: E402

__all__ = ["default_config", "describe", "list_envs", "make", "register"]


def _register_grids() -> None:
    from envs import grid

    for size in (10, 20, 30):
        register(
            f"grid{size}",
            grid.make_env,
            grid.default_config_fn(size, random_maps=False),
            description=f"committed {size}x{size} grid map (walls included), pure JAX",
        )
        register(
            f"grid{size}-random",
            grid.make_env,
            grid.default_config_fn(size, random_maps=True),
            description=f"random solvable {size}x{size} grid map per episode (pool), pure JAX",
        )
    register(
        "grid-file",
        grid.make_file_env,
        grid.default_config_fn(10, random_maps=False),
        description="a grid map read from a text or PNG file (map_path=PATH), pure JAX",
    )


_register_grids()


def _register_scenes() -> None:
    # Lazy "module:attr" references: MJX compiles nothing until a scene is made.
    what = {
        "e1": "E1 MuJoCo MJX scene",
        "e2": "E2 MuJoCo MJX scene (E1 + two bouncing cylinders)",
        "e2-static": "E2 with its two cylinders standing still at random places",
        "e2-patrol": "E2 with its two cylinders patrolling fixed segments at 0.2 m/s",
    }
    for name, description in what.items():
        register(
            name,
            "envs.mjx.env:make_env",
            f"envs.mjx.config:default_{name.replace('-', '_')}_config",
            description=f"{description} (mode=kinematic|dynamic, task=tour|random-goals)",
        )


_register_scenes()


def _register_fleets() -> None:
    register(
        "e1-fleet",
        "envs.mjx.fleet:make_env",
        "envs.mjx.fleet_config:default_e1_fleet_config",
        description="E1 with K robots, each a moving obstacle to the others "
        "(num_robots=1..16, task=tour|random-goals; kinematic mode)",
    )


_register_fleets()


def _register_random_scenes() -> None:
    what = {
        "scene-random": ("default_config", "E1-like scene, a new certified layout per episode"),
        "scene-random-movers": ("default_movers_config", "scene-random plus E2's two movers"),
    }
    for name, (config_fn, description) in what.items():
        register(
            name,
            "envs.scene_random:make_env",
            f"envs.scene_random:{config_fn}",
            description=f"{description} (mode=kinematic|dynamic, task=random-goals|random-pairs, "
            "held_out=True: the held-out layouts)",
        )


_register_random_scenes()
