"""``pierflow.scenarios``: the documented short path of ``pierflow.env.scenarios`` (the same module object)."""
import sys

from .env import scenarios as _module

sys.modules[__name__] = _module
