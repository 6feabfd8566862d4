"""Where COLMAP's own log messages go.

COLMAP logs through glog, which by default also opens a file per process and severity under ``/tmp``
(``.<host>.<user>.log.INFO.<date>.<pid>``, about 200 kB of mapper messages per clip) and never removes it:
on a cluster annotating millions of clips that fills the disk (it filled ours). Every pycolmap caller here
routes glog to stderr only: :func:`colmap_log` captures it into the clip's ``colmap.log``, and outside
such a block only errors are printed.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from pathlib import Path

# For a child process that imports pycolmap or runs the COLMAP CLI: glog reads these at start-up.
GLOG_ENV = {"GLOG_logtostderr": "1", "GLOG_minloglevel": "0"}

_INFO, _ERROR = 0, 2


def route_colmap_logs() -> None:
    """glog to stderr, no log files, errors only; idempotent and cheap, so a stage calls it before using
    pycolmap in whichever worker process runs it."""
    import pycolmap

    glog = pycolmap.logging
    # an empty destination turns a severity's file off; logtostderr alone is not enough, because some
    # pycolmap calls (bundle_adjustment, seen in 4.2.1) set it back to false
    for level in (glog.Level.INFO, glog.Level.WARNING, glog.Level.ERROR, glog.Level.FATAL):
        glog.set_log_destination(level, "")
    glog.logtostderr = True
    glog.alsologtostderr = True
    glog.minloglevel = _ERROR


def child_env() -> dict[str, str]:
    """This process's environment plus :data:`GLOG_ENV`, for ``subprocess.run(env=...)``."""
    return {**os.environ, **GLOG_ENV}


@contextlib.contextmanager
def colmap_log(path: Path) -> Iterator[None]:
    """Append everything COLMAP logs (INFO and up) to ``path`` while the block runs: the process's stderr,
    where glog writes, is redirected into it. After the block glog is back to errors only."""
    import pycolmap

    route_colmap_logs()
    sys.stderr.flush()
    saved = os.dup(2)
    with open(path, "ab") as f:
        os.dup2(f.fileno(), 2)
        pycolmap.logging.minloglevel = _INFO
        try:
            yield
        finally:
            pycolmap.logging.minloglevel = _ERROR
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
