"""``pierflow.kinematics``: the documented short path of ``pierflow.env.kinematics`` (the same module object)."""
import sys

from .env import kinematics as _module

sys.modules[__name__] = _module
