"""The capture method: differential-game pursuit and the closed circular pipeline.

Pure numerics (numpy, numba): arrays in, arrays out, no I/O, no asyncio.

numba's on-disk cache (`cache=True`) checks only the source file of the function it
compiled, not of the functions it calls: after an edit to `pipeline.py`, a cached
`step_kernel` would run the old pipeline. So the cache lives in a folder named by a hash
of this package's sources, set before numba is imported (unless NUMBA_CACHE_DIR is set).
"""

import hashlib
import os
import sys
from pathlib import Path


def _cache_dir() -> str:
    here = Path(__file__).parent
    h = hashlib.sha1()
    for f in sorted(here.glob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return str(here / "__pycache__" / f"numba-{h.hexdigest()[:12]}")


if "NUMBA_CACHE_DIR" not in os.environ and "numba" not in sys.modules:
    os.environ["NUMBA_CACHE_DIR"] = _cache_dir()
