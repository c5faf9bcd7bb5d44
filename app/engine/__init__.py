"""The engine: pure NumPy/Numba, one module per stage of the paper. Never imports Qt."""

import os as _os

# Numba's on-disk cache must be writable; the package folder may not be (installed wheels,
# bundles) and HOME may be read-only (CI). Pick a user cache unless the caller chose one.
if "NUMBA_CACHE_DIR" not in _os.environ:
    _base = _os.environ.get("XDG_CACHE_HOME") or _os.path.join(_os.path.expanduser("~"), ".cache")
    _dir = _os.path.join(_base, "wrinkle-studio", "numba")
    try:
        _os.makedirs(_dir, exist_ok=True)
        if _os.access(_dir, _os.W_OK):
            _os.environ["NUMBA_CACHE_DIR"] = _dir
    except OSError:
        pass
