"""Learning environments (Gymnasium): the ring's ego as an agent, and every equipped car
of an open road acting through one shared policy.

Importing this package registers ``hsc_cosim/Ring-v0`` with Gymnasium; without the
import, ``gymnasium.make("hsc_cosim.envs:hsc_cosim/Ring-v0")`` imports it itself
(Gymnasium 1.x finds a third party's environments by such a module name only: it has no
entry-point plug-ins since 1.0). Needs the ``rl`` extra (``pip install hsc-cosim[rl]``).
"""

from __future__ import annotations

try:
    import gymnasium
except ImportError as err:  # pragma: no cover - the extra is missing
    raise ImportError("hsc_cosim.envs needs Gymnasium: pip install 'hsc-cosim[rl]'") from err

RING_ID = "hsc_cosim/Ring-v0"

if RING_ID not in gymnasium.registry:
    gymnasium.register(id=RING_ID, entry_point="hsc_cosim.envs.ring:RingEnv")
