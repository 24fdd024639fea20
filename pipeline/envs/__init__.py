"""Environment factories, observation specs and scripted experts."""


def make_env(task: str, seed: int, max_steps: int):
    """A Meta-World or a Robomimic (robosuite) env: both offer reset, step, obs_dim, action_dim, close."""
    from pipeline.envs.robomimic import RobomimicEnv, is_robomimic_task

    if is_robomimic_task(task):
        return RobomimicEnv(task, seed=seed, max_steps=max_steps)
    from pipeline.envs.metaworld import MetaWorldEnv

    return MetaWorldEnv(task, seed=seed, max_steps=max_steps)
