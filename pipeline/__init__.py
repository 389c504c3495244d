"""VBI Vision's science: video in, bridge displacement, vehicle and spectrogram out.

A pure library: nothing here imports a web, queue or database library, nor ``app`` or ``workers``.
"""

__version__ = "0.1.0"
