"""The saved state on disk (``--state-file PATH``): the pipeline's
:meth:`~gyrod.pipeline.Pipeline.export_state` as JSON.

Writing is atomic: a temporary file in the same directory, flushed and fsynced, then
``os.replace`` over the old one, then the directory fsynced, so a power cut or a
``kill -9`` leaves either the old state or the new one, never a torn file.  Reading never
crashes the daemon: a missing file is normal (first start), and a corrupt, unreadable or
foreign file is logged in one line and ignored (the daemon warms up fresh).
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
from pathlib import Path
from typing import Any

from gyrod.errors import ConfigError

log = logging.getLogger("gyrod.state")


def check_writable(path: str, key: str = "state_file") -> None:
    """ConfigError naming ``key`` when the state file's directory does not exist or is not
    writable, or the path is a directory (checked before anything opens)."""
    p = Path(path)
    d = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise ConfigError(f"{key} {path!r} is a directory; give a file path, e.g. /var/lib/gyrod/state.json")
    if not d.is_dir():
        raise ConfigError(f"{key} {path!r}: directory {str(d)!r} does not exist")
    if not os.access(d, os.W_OK | os.X_OK):
        raise ConfigError(f"{key} {path!r}: directory {str(d)!r} is not writable by this user")


def write_state(path: str, state: dict[str, Any]) -> None:
    """Write ``state`` as JSON atomically (see the module docstring).  OSError on failure
    (the old file is then untouched)."""
    p = Path(path)
    d = p.parent if str(p.parent) else Path(".")
    data = json.dumps(state, allow_nan=True, separators=(",", ":")).encode()
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=d)
    done = False
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
        done = True
    finally:
        if not done:  # whatever went wrong, no temporary is left behind
            Path(tmp).unlink(missing_ok=True)
    try:
        dfd = os.open(d, os.O_RDONLY)
    except OSError:
        return  # some file systems do not open directories; the replace itself is atomic
    try:
        os.fsync(dfd)
    except OSError:
        pass  # fsync of a directory is not supported everywhere
    finally:
        os.close(dfd)


def read_state(path: str) -> dict[str, Any] | None:
    """The saved state at ``path``, or None: absent (first start, logged at info), or
    unreadable / not JSON / not an object (logged as a warning naming the file and why)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        log.info("no saved state at %s yet: warming up fresh", path)
        return None
    except OSError as e:
        log.warning("saved state %s ignored: cannot read it (%s); warming up fresh", path, e.strerror or e)
        return None
    try:
        state = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        log.warning("saved state %s ignored: not valid JSON (%s); warming up fresh", path, e)
        return None
    if not isinstance(state, dict):
        log.warning("saved state %s ignored: not a JSON object; warming up fresh", path)
        return None
    return state
