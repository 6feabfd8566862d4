"""Ground-truth readers: convert benchmark formats to the vggt-omega unified layout.

One module per format; :mod:`annotate.gt.registry` lists them, detects a format from its files and
converts. All readers return camera-from-world poses in OpenCV axes and pixel intrinsics with pixel
centres at integer coordinates; ``Scene.extra`` (meta.json) says what is GT and what is a reference.
"""

from annotate.gt.base import GTError, ReaderOptions
from annotate.gt.registry import FORMAT_NAMES, READERS, ConvertResult, GTFormat, convert, detect_format, read_gt

__all__ = [
    "FORMAT_NAMES",
    "READERS",
    "ConvertResult",
    "GTError",
    "GTFormat",
    "ReaderOptions",
    "convert",
    "detect_format",
    "read_gt",
]
