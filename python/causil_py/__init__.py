"""causil's files from Python: read recordings (MCAP) and policies (safetensors), record
confounded demonstrations in Gymnasium environments, export to Minari and ``imitation``.

* :func:`load_recording` reads a recording into a :class:`Recording` of :class:`Episode`
  numpy arrays; :func:`to_transitions` flattens it into the ``obs``/``acts``/``next_obs``/
  ``dones`` layout of the ``imitation`` library's ``Transitions``;
* :func:`load_policy` reads a policy file into a callable :class:`Policy` that computes
  actions exactly as causil does;
* :class:`TcnWrapper` (needs gymnasium) adds causil's temporally correlated noise to any
  Gymnasium environment's actions, :func:`record` writes what an actor did in it as a
  causil recording (:class:`RecordingWriter` writes episodes given as arrays);
* :func:`to_minari` and :func:`to_trajectories` export a recording to Minari and to
  ``imitation``'s ``TrajectoryWithRew`` layout.
"""

__version__ = "0.1.0"

from .export import to_minari, to_trajectories
from .noise import Tcn, derive, episode_seeds
from .policy import Policy, load_policy
from .recording import Episode, Recording, load_recording, to_transitions
from .writer import RecordingWriter, record

__all__ = [
    "Episode",
    "Policy",
    "Recording",
    "RecordingWriter",
    "Tcn",
    "TcnWrapper",
    "derive",
    "episode_seeds",
    "load_policy",
    "load_recording",
    "record",
    "to_minari",
    "to_trajectories",
    "to_transitions",
]


def __getattr__(name):
    """:class:`TcnWrapper` on first use, so the readers need no gymnasium."""
    if name == "TcnWrapper":
        from .tcn_wrapper import TcnWrapper

        return TcnWrapper
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
