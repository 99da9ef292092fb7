"""Damaged image files, as the fuzzing of tests/test_fuzz_inputs.py makes them: the
cases of docs/bad-input.md for what a codec says about a file (it was printed on a line
of its own above kembla's, or, for a JPEG decoded in part, not at all)."""

from refusals import EXAMPLES, Case, copy_example, edit

JPEG = EXAMPLES / "dbat-camcal" / "images" / "P8250021.JPG"


def _measure_one(name, write):
    """A prepare: the DBAT example's measure file on one image ``name``, written by ``write(path)``."""
    def prepare(d):
        copy_example(d)
        (d / "one.txt").write_text(f"# id, path\n1, {name}\n")
        edit(d / "measure.toml", 'file = "images.txt"', 'file = "one.txt"')
        write(d / name)
        return ["measure", "measure.toml", "--out", "out"]
    return prepare


def _png(shape=(1704, 2272)) -> bytes:
    import cv2
    import numpy as np
    ramp = (np.arange(shape[0] * shape[1]) % 251).reshape(shape).astype(np.uint8)
    return cv2.imencode(".png", ramp)[1].tobytes()


def _cut_png(path):
    data = _png()
    path.write_bytes(data[:len(data) // 2])


def _png_without_header(path):
    data = _png()
    path.write_bytes(data[:12] + b"IHDX" + data[16:])   # the first chunk's type renamed


def _cut_jpeg(path):
    data = JPEG.read_bytes()
    path.write_bytes(data[:len(data) // 2])


def _damaged_jpeg(path):
    data = bytearray(JPEG.read_bytes())
    for k in range(5000, len(data), 20000):  # a few bytes of the entropy-coded data flipped
        data[k] ^= 0x55
    path.write_bytes(bytes(data))


CASES = [
    Case("a PNG file cut short (libpng's own line above kembla's)", "measure", _measure_one("x.png", _cut_png),
         "kembla measure: error: x.png: cannot read the image (libpng error: Read Error)"),
    Case("a PNG whose first chunk is not IHDR (OpenCV's log line above kembla's)", "measure",
         _measure_one("x.png", _png_without_header),
         "kembla measure: error: x.png: cannot read the image (IHDR chunk shall be first. This data may be broken "
         "or malformed.)"),
    Case("a JPEG file cut short (measured, its lower half grey)", "measure", _measure_one("x.jpg", _cut_jpeg),
         "kembla measure: error: x.jpg: a damaged image file, decoded only in part (Premature end of JPEG file)",
         partial=True),
    Case("a JPEG with damaged data (measured with the damage)", "measure", _measure_one("x.jpg", _damaged_jpeg),
         "kembla measure: error: x.jpg: a damaged image file, decoded only in part (Corrupt JPEG data: bad "
         "Huffman code)"),
    Case("a 1 x 1 px image", "measure", _measure_one("x.png", lambda p: p.write_bytes(_png((1, 1)))),
         "kembla measure: error: x.png: image is 1 x 1 px, the camera 2272 x 1704"),
]
