"""Output and input of runs.

``writer`` (H5MD, collective), ``xdmf`` (ParaView sidecar), ``checkpoint``
(restart on any rank count), ``reader`` (:func:`open_run`, serial, no MPI),
``plot`` (``pmpar plot``).
"""

from .reader import open_run

__all__ = ["open_run"]
