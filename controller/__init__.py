"""The rig side: the paper's law, the arm model, the simulator, the runtime and the bus protocol."""

from controller.jitcache import invalidate_if_stale

invalidate_if_stale()  # before any @njit(cache=True) module loads its cache
