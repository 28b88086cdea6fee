"""Systems for other tools: :func:`to_control` (python-control)."""

from rtobjax.interop.control import ControlSystems, to_control

__all__ = ["ControlSystems", "to_control"]
