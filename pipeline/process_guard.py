"""Child processes that die with their parent (Linux parent-death signal).

A job worker killed with SIGKILL cannot clean up: without help its process pool (the forkserver and
the pool processes) lives on, re-parented to init, still computing and writing. The local pool
(:class:`pipeline.executor.ProcessPoolExecutor`) therefore runs :func:`die_with_parent` in every
pool process it starts. With the ``forkserver`` start method the chain is:

* the forkserver gets ``SIGKILL`` when the process that started it exits: it imports
  ``pipeline._forkserver_preload`` (``set_forkserver_preload``), which calls :func:`die_with_parent`
  (on its own it would wait for every pool process to close its "alive" pipe, and they wait for it);
* each pool process is a child of the forkserver and gets ``SIGKILL`` when the forkserver exits
  (``prctl(PR_SET_PDEATHSIG)`` in the pool initializer);
* the resource tracker exits once every process holding its pipe (the worker and its pool) is gone.

On other systems :func:`die_with_parent` does nothing and returns False.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys

__all__ = ["die_with_parent"]

PR_SET_PDEATHSIG = 1


def die_with_parent(sig: int = signal.SIGKILL) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent exits; True when set.

    The parent is the forking thread's process (Linux delivers the signal when the thread that forked
    this process exits). If the parent already died before the request took effect (this process
    was re-parented), the process exits at once, as the signal would have made it.
    """
    if not sys.platform.startswith("linux"):
        return False
    parent = os.getppid()
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
        errno = ctypes.get_errno()
        raise OSError(errno, f"prctl(PR_SET_PDEATHSIG) failed: {os.strerror(errno)}")
    if parent == 1 or os.getppid() != parent:
        os._exit(1)  # the parent is already gone: no one will ever collect this process's work
    return True
