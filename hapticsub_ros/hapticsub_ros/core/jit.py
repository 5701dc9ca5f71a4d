"""numba's options for the project's kernels (one place), and where their cache lives.

Every module that defines a kernel takes its options from here (directly or through
springs), so this module runs before any kernel is defined: numba makes a kernel's cache
locator when the kernel is defined, from `numba.config.CACHE_DIR` (numba 0.68's
`UserProvidedCacheLocator`; set on numba.config after `import numba`, which read
NUMBA_CACHE_DIR once; numba reads its NUMBA_* environment again only when that changes, and
the package never changes it). The folder is named by the core's sources
(core/user_dirs.py): a kernel never runs machine code compiled from another core. Every
cache=True kernel defined after this import is cached there: the package's, and the tests'
and benchmarks' kernels, which call its helpers.

When that folder cannot be made or written, `CACHE` is off: each process compiles its
kernels (one warning says where and why), and nothing is cached beside the sources.
"""
import warnings

import numba as nb

from hapticsub_ros.core.user_dirs import kernel_folder, kernel_root


def _cache_dir():
    """The kernels' cache folder, or None (with a warning) when it cannot be used."""
    try:
        return kernel_folder()
    except OSError as exc:
        warnings.warn(f'{kernel_root()}: numba\'s kernel cache is off, each process compiles '
                      f'its kernels ({exc})', RuntimeWarning, stacklevel=2)
        return None


CACHE_DIR = _cache_dir()
if CACHE_DIR is not None:
    nb.config.CACHE_DIR = CACHE_DIR
CACHE = dict(cache=CACHE_DIR is not None)
JIT = dict(CACHE, nogil=True, fastmath=False, error_model='numpy')
# The integrators' step kernels: reassociation and contraction allowed, no NaN/inf shortcuts.
FAST = dict(JIT, fastmath={'nsz', 'arcp', 'contract', 'afn', 'reassoc'})
