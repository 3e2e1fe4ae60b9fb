"""Controllers. Each module is one controller with ``update(t, q_measured, force_measured) -> tau``."""
from forcectl.control.base import Controller
from forcectl.control.hybrid_observer import HybridObserverController, ObserverGains

__all__ = ["Controller", "HybridObserverController", "ObserverGains"]
