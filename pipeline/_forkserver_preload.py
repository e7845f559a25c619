"""Imported only by the multiprocessing forkserver (``set_forkserver_preload``), never by other code.

Importing it makes the forkserver die with the process that started it
(:func:`pipeline.process_guard.die_with_parent`). Without it, a SIGKILLed worker leaves its
forkserver alive: every pool process holds the pipe whose end-of-file would stop the forkserver, and
the pool processes in turn wait for the forkserver.
"""

from __future__ import annotations

from pipeline.process_guard import die_with_parent

die_with_parent()
