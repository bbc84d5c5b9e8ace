"""Child processes that take Ctrl-C the way a terminal user's would."""

from __future__ import annotations

import signal


def default_sigint() -> None:
    """``preexec_fn`` for a child that must see SIGINT: a shell's background job inherits SIGINT
    ignored (and Python then never raises KeyboardInterrupt), so the test restores the default."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
