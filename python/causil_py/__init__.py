"""Read causil's files from Python: recordings (MCAP) and policies (safetensors).

* :func:`load_recording` reads a recording into a :class:`Recording` of :class:`Episode`
  numpy arrays;
* :func:`to_transitions` flattens it into the ``obs``/``acts``/``next_obs``/``dones`` layout
  of the ``imitation`` library's ``Transitions`` and of Minari;
* :func:`load_policy` reads a policy file into a callable :class:`Policy` that computes
  actions exactly as causil does.
"""

from .policy import Policy, load_policy
from .recording import Episode, Recording, load_recording, to_transitions

__all__ = [
    "Episode",
    "Policy",
    "Recording",
    "load_policy",
    "load_recording",
    "to_transitions",
]
__version__ = "0.1.0"
