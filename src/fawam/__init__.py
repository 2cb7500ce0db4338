"""fawam: force-aware world action models for contact-rich manipulation.

Importing the package registers the suite's Gymnasium ids, as `gym_aloha` and `gym_pusht` do:
`import fawam` then `gym.make("fawam/EraseWhiteboard-v1")` (the FR3 arm; `-v0`: the floating tool). MuJoCo loads only with the first env.
"""

from fawam.sim import register_envs as _register_envs

__version__ = "0.1.0"

_register_envs()
