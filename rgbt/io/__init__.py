"""Image reading: one place that turns a file into an array and names the file when it cannot.

Thermal cameras hand their data over in several shapes, and the calibration and the dataset each
need the most faithful scalar the file holds:

- 8-bit grey (already tone-mapped by the camera), 16-bit grey PGM/PNG/TIFF (raw counts), float TIFF;
- radiometric JPEGs: DJI R-JPEG (raw uint16 in the APP3 segments, e.g. Mavic 2 Enterprise Advanced)
  and FLIR R-JPEG (an ``FFF`` record stream in the APP1 ``FLIR`` segments holding a PNG or raw image);
- false-colour ("palette") images, where the scalar is recovered by projecting every pixel onto the
  palette's colour curve: a known palette (iron, rainbow, white-hot, black-hot, jet, ...) when the
  colours fit it, otherwise a curve inferred from the image's own colours. Luminance would not do:
  iron and rainbow palettes are not monotonic in brightness.

``read_thermal(path, mode)`` picks among these and says in its ``info`` dict what it did.

Modules: :mod:`~rgbt.io.images` (``read_image``), :mod:`~rgbt.io.jpeg` (marker segments),
:mod:`~rgbt.io.radiometric` (DJI / FLIR raw), :mod:`~rgbt.io.palettes`, :mod:`~rgbt.io.thermal`
(``read_thermal``). This package only re-exports them.
"""

from rgbt.io.images import IMAGE_SUFFIXES, ImageReadError, read_image
from rgbt.io.palettes import PALETTES, infer_palette, palette_lut, palette_to_scalar
from rgbt.io.radiometric import read_radiometric_jpeg
from rgbt.io.thermal import THERMAL_MODES, read_thermal

__all__ = [
    "IMAGE_SUFFIXES",
    "ImageReadError",
    "read_image",
    "read_thermal",
    "read_radiometric_jpeg",
    "palette_to_scalar",
    "infer_palette",
    "palette_lut",
    "PALETTES",
    "THERMAL_MODES",
]
