"""The camera between the light and the file: lens vignetting, the colour filter mosaic
and its demosaicing, the tone curve and JPEG compression. Each is optional; with none,
the photograph is the sensor's linear DN (``render.sensor_model``).

* Vignetting (``[render] vignetting``): the lens passes less light away from the axis.
  The radiance is multiplied by V(r) = 1 + v₁ r² + v₂ r⁴ + v₃ r⁶ (r in mm from the
  principal point, like the distortion polynomial), and, with ``natural_vignetting``,
  by cos⁴ of the field angle (the cos⁴ law of an aberration-free lens).
* Bayer mosaic (``[render.sensor] bayer = "RGGB"`` etc.): each pixel sees one colour
  filter; a grey scene gives each filter's relative ``colour_response`` (a pixel's
  quantum efficiency is scaled by it), then the camera interpolates the missing colours
  (OpenCV's bilinear ``demosaicing``, or ``"vng"``/``"ea"``: variable number of
  gradients, edge-aware), white-balances them (divides by the responses) and writes
  colour. The measurement takes the luma of the colour image.
* Tone curve (``tone = "srgb"``): the sRGB transfer function (IEC 61966-2-1) on the
  signal above black, as a camera's JPEG engine applies it.
* JPEG (``jpeg_quality``): 8-bit, OpenCV's encoder (4:2:0 chroma subsampling for colour).
"""

from __future__ import annotations

import numpy as np

BAYER_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")
DEMOSAICING = ("bilinear", "vng", "ea")
TONES = ("linear", "srgb")


def vignetting_map(camera, coefficients=(), natural: bool = False) -> np.ndarray | None:
    """V(u, v) over the format (H, W), or None when there is no vignetting."""
    coefficients = [float(c) for c in coefficients]
    if not any(coefficients) and not natural:
        return None
    H, W = camera.height_px, camera.width_px
    x, y = camera.pixel_to_image(np.arange(W)[None, :] + 0.5, np.arange(H)[:, None] + 0.5)
    r2 = (x - camera.xp) ** 2 + (y - camera.yp) ** 2
    v = 1.0 + sum(c * r2 ** (k + 1) for k, c in enumerate(coefficients))
    if natural:
        v = v * (camera.c ** 2 / (camera.c ** 2 + r2)) ** 2   # cos⁴ of the field angle
    return np.maximum(v, 0.0)


def bayer_channels(shape, pattern: str) -> np.ndarray:
    """Channel index (0 R, 1 G, 2 B) of every pixel of a Bayer mosaic (H, W)."""
    code = {"R": 0, "G": 1, "B": 2}
    tile = np.array([[code[pattern[0]], code[pattern[1]]], [code[pattern[2]], code[pattern[3]]]])
    H, W = shape
    return np.tile(tile, ((H + 1) // 2, (W + 1) // 2))[:H, :W]


def _cv2_code(pattern: str, method: str):
    import cv2
    # OpenCV names a Bayer pattern by the second row's first two pixels
    name = {"RGGB": "BG", "BGGR": "RG", "GRBG": "GB", "GBRG": "GR"}[pattern]
    suffix = {"bilinear": "", "vng": "_VNG", "ea": "_EA"}[method]
    return getattr(cv2, f"COLOR_Bayer{name}2BGR{suffix}")


def demosaic(dn: np.ndarray, pattern: str, method: str, response, black: float, top: int) -> np.ndarray:
    """The camera's colour image (H, W, 3, BGR) from the mosaic's DN: interpolated,
    then white-balanced so that a grey scene is grey again."""
    import cv2
    src = dn.astype(np.uint8 if top <= 255 else np.uint16)
    if method == "vng" and src.dtype != np.uint8:  # OpenCV's VNG takes 8-bit input only
        method = "bilinear"
    bgr = cv2.demosaicing(src, _cv2_code(pattern, method)).astype(np.float64)
    gains = np.array([1.0 / response[2], 1.0 / response[1], 1.0 / response[0]])   # B, G, R
    return np.clip(black + (bgr - black) * gains, 0, top)


def tone(dn: np.ndarray, black: float, top: int, curve: str) -> np.ndarray:
    """The tone curve on the signal above black, back in DN of the same range."""
    if curve == "linear":
        return dn
    s = np.clip((dn - black) / max(top - black, 1e-12), 0.0, 1.0)
    srgb = np.where(s <= 0.0031308, 12.92 * s, 1.055 * s ** (1 / 2.4) - 0.055)
    return black + srgb * (top - black)


def jpeg(image: np.ndarray, bits: int, quality: int) -> np.ndarray:
    """8-bit JPEG round trip (grey or BGR); the result is in 8-bit DN."""
    import cv2
    img8 = np.clip(np.round(image / 2 ** (bits - 8)), 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", img8, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    return cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)


def luma(image: np.ndarray) -> np.ndarray:
    """Grey values of a photograph: itself, or the Rec. 601 luma of a BGR image (what
    ``cv2.cvtColor(..., COLOR_BGR2GRAY)`` computes, in floating point)."""
    if image.ndim == 2:
        return image
    return 0.114 * image[..., 0] + 0.587 * image[..., 1] + 0.299 * image[..., 2]
