"""The sequence folder format (Arborist's own recording layout; ``docs/sequence-format.md``).

* :mod:`~pipeline.io.sequence.records`: the records read from a folder (calibration, frames, truth);
* :mod:`~pipeline.io.sequence.files`: reading and writing its files (atomically);
* :mod:`~pipeline.io.sequence.folder`: :class:`~pipeline.io.sequence.files.SequenceFolder`, the
  reader, and the file names.
"""
