"""An image file decoded by OpenCV, with what its codecs say kept off the terminal.

libpng, libjpeg, libtiff and OpenCV's own log write their complaints about a file
straight to the process's standard error (file descriptor 2), past Python: a truncated
PNG printed ``libpng error: Read Error`` above kembla's one error line, a PNG without
its header ``[ERROR:0@6.870] global grfmt_png.cpp:296 readHeader IHDR chunk shall be
first``. Here they are caught and become part of the error: a file OpenCV cannot
decode names the codec's reason, and a JPEG that libjpeg decodes only in part (cut
short, or a damaged entropy-coded segment, the rest filled in grey) is refused rather
than measured. Other notes on a file that decodes whole (a TIFF's extra samples, an
sRGB profile) are dropped."""

from __future__ import annotations

import os
import re
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from kembla.adjust.errors import InputError

# libjpeg's warnings for data it could not decode (JWRN_JPEG_EOF, JWRN_HIT_MARKER, ...)
PARTLY_DECODED = ("Premature end of JPEG file", "Corrupt JPEG data")
_OPENCV_LOG_PREFIX = re.compile(r"^\[\s*[A-Z]+:\d+@[\d.]+\]\s+global\s+\S+\s+\S+\s+")


@contextmanager
def _stderr_into(lines: list):
    """File descriptor 2 goes to a temporary file inside the block; its lines are
    appended to ``lines`` (without OpenCV's log prefix, which holds a time stamp)."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read().decode("utf-8", errors="replace")
            lines += [_OPENCV_LOG_PREFIX.sub("", ln).strip() for ln in text.splitlines() if ln.strip()]


def decode_image(path: Path) -> np.ndarray:
    """The image of the file ``path`` as OpenCV reads it (``cv2.IMREAD_UNCHANGED``: its
    own depth and channels); an ``InputError`` naming the codec's reason when it cannot,
    or when a JPEG decodes only in part."""
    import cv2
    said: list[str] = []
    with _stderr_into(said):
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{path}: cannot read the image" + (f" ({said[0]})" if said else ""))
    damaged = [s for s in said if s.startswith(PARTLY_DECODED)]
    if damaged:
        raise InputError(f"{path}: a damaged image file, decoded only in part ({damaged[0]})")
    return img
