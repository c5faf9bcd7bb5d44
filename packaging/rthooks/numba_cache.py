"""PyInstaller runtime hook: Numba's on-disk cache in the user cache folder, also when frozen.

`app.engine` sets NUMBA_CACHE_DIR to ~/.cache/wrinkle-studio/numba when unset (the bundle is
read-only). Numba only uses that folder for a kernel whose source file exists, and in a bundle
a function's `co_filename` is relative to the bundle (`app/engine/height.py`): Numba then falls
back to ~/.cache/numba under a name that depends on the current folder, so a start from another
folder compiles everything again. The spec bundles the engine's sources; this hook makes the
paths Numba sees absolute in the bundle, so the cache is found from any folder.
"""

import os
import sys

import app.engine  # noqa: F401  (chooses NUMBA_CACHE_DIR before Numba reads its configuration)
from numba.core import caching

_stock = caching.UserProvidedCacheLocator.from_function.__func__


def _from_function(cls, py_func, py_file):
    if not os.path.isabs(py_file):
        py_file = os.path.join(sys._MEIPASS, py_file)
    return _stock(cls, py_func, py_file)


caching.UserProvidedCacheLocator.from_function = classmethod(_from_function)
