"""``pierflow.sim``: the documented short path of ``pierflow.env.sim`` (the same module object)."""
import sys

from .env import sim as _module

sys.modules[__name__] = _module
