"""A dispatch mode that records which ops ran: proof that a fast path (or the plain one) was taken."""

from __future__ import annotations

from torch.utils._python_dispatch import TorchDispatchMode


class RecordedOps(TorchDispatchMode):
    """Records the name of every op dispatched under it (``aten.bmm.default``, ...)."""

    def __init__(self) -> None:
        super().__init__()
        self.names: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.names.append(str(func))
        return func(*args, **(kwargs or {}))
