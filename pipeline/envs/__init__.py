"""Environments, observation specs and scripted experts of the task suites (pipeline/suites)."""


class UnknownTaskError(ValueError):
    """A task name that no suite (or not the suite asked) has."""


def make_env(task: str, seed: int, max_steps: int):
    """A seeded env of any suite's task (its suite's factory): reset, step, reseed, obs_dim, action_dim, close."""
    from pipeline.suites import suite_for

    return suite_for(task).make_env(task, seed, max_steps)


def plain_scene(scene) -> None:
    """Turn off shadows and reflections in a MuJoCo scene: under osmesa's software rendering they
    made a 240 x 240 frame take 3.6x as long on Meta-World, 1.9x on Robomimic's Lift (measured)."""
    import mujoco

    scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
