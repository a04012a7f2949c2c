"""pierflow: PIER-Flow, physics-informed efficient rectified flow for mobile robot navigation.

The package follows the data flow of the book: ``scenarios`` -> ``sim`` -> ``observation`` ->
a controller (``mpc``, ``cbf``, ``bc``, ``diffusion``, ``policy``) -> chunks executed by the
simulator; ``collect`` / ``train`` / ``bench`` / ``deploy`` build on these.
"""
from .config import DT, OBS_DIM, E, H, K, M  # noqa: F401
from .controller import Controller, Plan, View, load_controller  # noqa: F401

__version__ = "0.1.0"


# ---------------------------------------------------------------------------------------------
# Gymnasium: ``pierflow/Navigation-v0`` (pierflow.gym_env), registered without importing
# gymnasium here (it would add ~0.1 s to every ``import pierflow``): now if gymnasium is already
# imported, otherwise the moment it is.  The entry-point string keeps pierflow.gym_env unloaded
# until ``gymnasium.make`` builds the environment.
# ---------------------------------------------------------------------------------------------
GYM_ENV_ID = "pierflow/Navigation-v0"


def _register_gym_env() -> None:
    from gymnasium.envs.registration import register, registry
    if GYM_ENV_ID not in registry:
        register(id=GYM_ENV_ID, entry_point="pierflow.gym_env:NavigationEnv")


class _RegisterWhenGymnasiumLoads:
    """A one-shot import hook: lets gymnasium import as usual, then registers our environment."""

    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        import importlib.util
        import sys
        if self in sys.meta_path:
            sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        exec_module = spec.loader.exec_module

        def exec_then_register(module):
            exec_module(module)
            _register_gym_env()

        spec.loader.exec_module = exec_then_register
        return spec


def _arrange_gym_registration() -> None:
    import sys
    if "gymnasium" in sys.modules:
        _register_gym_env()
    elif not any(isinstance(f, _RegisterWhenGymnasiumLoads) for f in sys.meta_path):
        sys.meta_path.insert(0, _RegisterWhenGymnasiumLoads())


_arrange_gym_registration()
