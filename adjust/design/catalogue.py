"""Cameras for network design: the ones Marshall (1989) used and digital cameras.

Film cameras are given "pixels" of 1 µm (comparator resolution), so a format of
60 x 80 mm is 60,000 x 80,000 px and an image precision of 3 µm is 3 px.
Every entry carries the image coordinate precision the design assumes.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..camera import Camera


@dataclass(frozen=True)
class CatalogueCamera:
    camera: Camera
    sigma_image_mm: float  # image coordinate precision
    note: str = ""

    @property
    def sigma_px(self) -> float:
        return self.sigma_image_mm / self.camera.pixel_pitch_mm[0]


def _film(cid, c, w_mm, h_mm, sigma_mm, note):
    pitch = 0.001
    return CatalogueCamera(Camera(c=c, width_px=int(round(w_mm / pitch)), height_px=int(round(h_mm / pitch)),
                                  pixel_pitch_mm=(pitch, pitch), id=cid, name=note), sigma_mm, note)


def _digital(cid, c, w_px, h_px, pitch_mm, sigma_px, note):
    return CatalogueCamera(Camera(c=c, width_px=w_px, height_px=h_px, pixel_pitch_mm=(pitch_mm, pitch_mm),
                                  id=cid, name=note), sigma_px * pitch_mm, note)


CATALOGUE: dict[str, CatalogueCamera] = {
    # Marshall (1989) ch. 8: Wild P32 terrestrial camera, 64.1 mm, 3 µm image precision
    # format 90 x 65 mm as in his SIMPAC example (§7.3); 80 x 60 mm usable in ch. 10
    "wild_p32": _film("wild_p32", 64.1, 90.0, 65.0, 0.003, "Wild P32, 64.1 mm, 90 x 65 mm, 3 µm"),
    # Marshall (1989) ch. 10: Jena UMK 10/1318, 100 mm, 13 x 18 cm plates
    "jena_umk_10_1318": _film("jena_umk_10_1318", 100.0, 180.0, 130.0, 0.003,
                              "Jena UMK 10/1318, 100 mm, 13 x 18 cm, 3 µm"),
    # modern digital cameras: pixel count and pitch; 0.1 px target centring
    "digital_24mp_24mm": _digital("digital_24mp_24mm", 24.0, 6000, 4000, 0.0039, 0.1,
                                  "24 Mpx full frame, 24 mm lens, 3.9 µm pixels"),
    "digital_12mp_8mm": _digital("digital_12mp_8mm", 8.0, 4000, 3000, 0.00155, 0.1,
                                 "12 Mpx, 8 mm lens, 1.55 µm pixels"),
    "machine_vision_2mp": _digital("machine_vision_2mp", 12.0, 1600, 1200, 0.005, 0.1,
                                   "2 Mpx machine-vision camera, 12 mm lens, 5 µm pixels"),
}


def digital_camera(cid: str, c: float, width_px: int, height_px: int, pixel_pitch_mm: float,
                   sigma_px: float = 0.1) -> CatalogueCamera:
    """A digital camera given by pixel count and pitch."""
    return _digital(cid, c, width_px, height_px, pixel_pitch_mm, sigma_px, cid)
